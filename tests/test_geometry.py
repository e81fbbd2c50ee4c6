import numpy as np
import pytest

from playful import geometry as g


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def test_quaternion_matrix_round_trip(rng):
    q = g.quat_normalize(rng.normal(size=(200, 4)))
    assert np.allclose(g.matrix_to_quat(g.quat_to_matrix(q)), q, atol=1e-12)
    R = g.quat_to_matrix(q)
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)


def test_quaternion_order_is_xyzw():
    # 90 degrees about z: x axis goes to y.
    q = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    assert np.allclose(g.quat_to_matrix(q) @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(g.xyzw_to_wxyz(q), [q[3], 0, 0, q[2]])
    assert np.allclose(g.wxyz_to_xyzw(g.xyzw_to_wxyz(q)), q)


def test_hamilton_product_composes_rotations(rng):
    a, b = g.quat_normalize(rng.normal(size=(2, 50, 4)))
    assert np.allclose(g.quat_to_matrix(g.quat_multiply(a, b)), g.quat_to_matrix(a) @ g.quat_to_matrix(b))
    assert np.allclose(g.quat_multiply(a, g.quat_conjugate(a))[:, :3], 0, atol=1e-12)


def test_rotvec_round_trip_including_near_pi(rng):
    axes = rng.normal(size=(100, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, 3.1, 97), [0.0, 1e-9, np.pi - 1e-6]])
    v = axes * angles[:, None]
    assert np.allclose(g.matrix_to_rotvec(g.rotvec_to_matrix(v)), v, atol=1e-6)
    assert np.allclose(g.rotvec_to_matrix(np.array([0, 0, np.pi / 2])) @ [1, 0, 0], [0, 1, 0])


def test_slerp_endpoints_midpoint_and_shorter_arc():
    q0 = np.array([0.0, 0.0, 0.0, 1.0])
    q1 = g.matrix_to_quat(g.rotvec_to_matrix(np.array([0.0, 0.0, 1.0])))
    assert np.allclose(g.quat_slerp(q0, q1, 0.0), q0)
    assert np.allclose(g.quat_slerp(q0, q1, 1.0), q1)
    mid = g.quat_slerp(q0, -q1, 0.5)  # -q1 is the same rotation: must still take the short way
    assert np.allclose(g.matrix_to_rotvec(g.quat_to_matrix(mid)), [0, 0, 0.5])


def test_relative_action_is_next_centre_in_current_camera_frame():
    # Camera 0 at the origin looking along world +x (OpenCV z forward = world x).
    R0 = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float)
    T0 = g.pose_from_rt(R0, [0.0, 0.0, 1.0])
    T1 = g.pose_from_rt(R0, [0.5, 0.0, 1.0])  # moved 0.5 m forward
    T2 = g.pose_from_rt(R0, [0.5, 0.2, 1.0])  # then 0.2 m to the world +y = camera left
    trans, rot = g.relative_actions(np.stack([T0, T1, T2]))
    assert np.allclose(trans, [[0, 0, 0.5], [-0.2, 0, 0]])
    assert np.allclose(rot, 0)


def test_relative_action_matches_matrix_definition(rng):
    T = g.pose_from_tq(rng.normal(size=(20, 3)), g.quat_normalize(rng.normal(size=(20, 4))))
    trans, rot = g.relative_actions(T)
    rel = g.invert_pose(T[:-1]) @ T[1:]
    assert np.allclose(trans, rel[:, :3, 3], atol=1e-12)
    assert np.allclose(g.rotvec_to_matrix(rot), rel[:, :3, :3], atol=1e-12)
    # Differencing world-to-camera translations (the paper's scripts' bug) gives something else.
    wrong = np.diff(g.invert_pose(T)[:, :3, 3], axis=0)
    assert not np.allclose(wrong, trans, atol=1e-3)
