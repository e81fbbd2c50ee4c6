"""Actions: relative poses between kept frames, validity, and the normalisations."""

from __future__ import annotations

import numpy as np
import pytest

from playful import geometry as g
from playful.ingest.actions import RUN_MAX_PERCENTILE, ACTION_NORMS, compute_actions


@pytest.fixture
def poses():
    rng = np.random.default_rng(11)
    T = g.pose_from_tq(rng.normal(size=(12, 3)), g.quat_normalize(rng.normal(size=(12, 4))))
    valid = np.ones(12, dtype=bool)
    valid[[4, 9]] = False
    return T, valid


def test_actions_match_matrix_algebra(poses):
    T, valid = poses
    actions = compute_actions(T, valid, norm="none")
    rel = np.linalg.inv(T[:-1]) @ T[1:]
    ok = actions.valid[:-1]
    assert np.allclose(actions.raw_action[:-1][ok], rel[ok, :3, 3], atol=1e-12, rtol=0)
    assert np.allclose(g.rotvec_to_matrix(actions.rot_delta[:-1][ok]), rel[ok, :3, :3], atol=1e-12, rtol=0)
    assert np.array_equal(actions.action, actions.raw_action, equal_nan=True) and actions.scale == 1.0


def test_valid_needs_both_poses_and_invalid_is_nan(poses):
    T, valid = poses
    actions = compute_actions(T, valid)
    expected = [True, True, True, False, False, True, True, True, False, False, True, False]
    assert actions.valid.tolist() == expected
    for field in (actions.action, actions.raw_action, actions.rot_delta):
        assert np.isnan(field[~actions.valid]).all() and np.isfinite(field[actions.valid]).all()


def test_run_max_scales_a_robust_maximum_to_one(poses):
    T, valid = poses
    actions = compute_actions(T, valid, norm="run-max")
    raw = np.linalg.norm(actions.raw_action[actions.valid], axis=1)
    assert actions.scale == pytest.approx(np.percentile(raw[raw > 0], RUN_MAX_PERCENTILE))
    assert np.allclose(actions.action * actions.scale, actions.raw_action, equal_nan=True)


def test_run_max_is_not_ruined_by_one_outlier_step():
    # 100 steps of 1 cm and one VO glitch of 10 m: the glitch must not shrink the others to 0.001
    steps = np.full(101, 0.01)
    steps[50] = 10.0
    centres = np.concatenate([[0.0], np.cumsum(steps)])
    T = np.tile(np.eye(4), (len(centres), 1, 1))
    T[:, 2, 3] = centres
    actions = compute_actions(T, np.ones(len(centres), dtype=bool), norm="run-max")
    norms = np.linalg.norm(actions.action[actions.valid], axis=1)
    assert actions.scale == pytest.approx(0.01)
    assert np.median(norms) == pytest.approx(1.0) and norms.max() == pytest.approx(1000.0)


def test_unit_gives_directions_and_zero_for_no_motion(poses):
    T, valid = poses
    T = T.copy()
    T[2] = T[1]  # no motion from frame 1 to 2
    actions = compute_actions(T, valid, norm="unit")
    norms = np.linalg.norm(actions.action[actions.valid], axis=1)
    assert np.allclose(np.delete(norms, 1), 1.0, atol=1e-12) and norms[1] == 0.0
    assert actions.scale == 1.0


def test_still_recording_has_scale_one():
    T = np.tile(np.eye(4), (5, 1, 1))
    actions = compute_actions(T, np.ones(5, dtype=bool), norm="run-max")
    assert actions.scale == 1.0 and np.array_equal(actions.action[:-1], np.zeros((4, 3)))
    none_valid = compute_actions(T, np.zeros(5, dtype=bool))
    assert none_valid.scale == 1.0 and not none_valid.valid.any()
    single = compute_actions(T[:1], np.ones(1, dtype=bool))
    assert single.action.shape == (1, 3) and not single.valid.any()


def test_world_to_camera_differencing_bug_is_caught():
    # Camera looking along world +x (OpenCV z = world x), turned 90 degrees about its y
    # axis between frames while moving 1 m along world +x: 1 m straight ahead in camera 0.
    R0 = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float)
    R1 = R0 @ g.rotvec_to_matrix(np.array([0, np.pi / 2, 0]))
    T = np.stack([g.pose_from_rt(R0, [0, 0, 1]), g.pose_from_rt(R1, [1, 0, 1])])
    actions = compute_actions(T, np.ones(2, dtype=bool), norm="none")
    assert np.allclose(actions.raw_action[0], [0, 0, 1], atol=1e-12)
    assert np.allclose(actions.rot_delta[0], [0, np.pi / 2, 0], atol=1e-12)
    # The bug: the difference of world-to-camera translations is (1, 0, 0) here, not (0, 0, 1).
    T_cw = g.invert_pose(T)
    wrong = T_cw[1, :3, 3] - T_cw[0, :3, 3]
    assert np.allclose(wrong, [1, 0, 0], atol=1e-12)
    assert not np.allclose(wrong, actions.raw_action[0], atol=1e-3)


def test_unknown_norm_lists_valid_ones(poses):
    assert list(ACTION_NORMS) == ["run-max", "unit", "none"]
    with pytest.raises(ValueError, match="run-max, unit, none"):
        compute_actions(*poses, norm="max")
    with pytest.raises(ValueError, match="expected \\(3, 4, 4\\)"):
        compute_actions(np.zeros((2, 4, 4)), np.ones(3, dtype=bool))


def test_no_action_spans_two_pose_segments():
    # VO re-initialised between frames 2 and 3: both keep their poses, the step between them is no action
    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, 0, 3] = [0.0, 1.0, 2.0, 3.0, 4.0]
    actions = compute_actions(T, np.ones(5, dtype=bool), norm="none", segment=np.array([0, 0, 0, 1, 1]))
    assert actions.valid.tolist() == [True, True, False, True, False]
    np.testing.assert_allclose(actions.raw_action[[0, 1, 3]], [[1.0, 0, 0]] * 3)
    assert np.isnan(actions.raw_action[2]).all()
    with pytest.raises(ValueError, match="segment"):
        compute_actions(T, np.ones(5, dtype=bool), segment=np.zeros(4))
