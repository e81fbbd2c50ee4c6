"""Ideal IMU signals agree with the poses they were derived from (playful.synth.imu)."""

from __future__ import annotations

import numpy as np
import pytest

from playful.geometry import matrix_to_rotvec, quat_multiply, quat_to_matrix
from playful.synth import imu
from playful.synth.trajectory import STILL, Script, random_wobble, realise
from tests.synth.helpers import room_scene

SCENE = room_scene()


def fast_script() -> Script:
    """Quick turns, tilts, a shake with gait bob and a curved glide: the hardest case for integration."""
    s = Script(SCENE.grabber)
    s.start((1.0, 1.0, 1.4), 0.0, 0.5, 0.0)
    s.key(0.8, pos=(1.5, 1.2, 1.3), yaw=2.5, pitch=0.7, roll=0.1)
    s.key(0.15, env=(1, 1, 1))
    s.hold(1.0, env=(1, 1, 1))
    s.key(0.2, env=(1, 0, 0))
    s.key(1.0, pos=(2.0, 2.0, 1.2), yaw=-1.0, stop=False)
    s.key(0.7, pos=(2.5, 2.0, 1.4), pitch=0.3)
    return s


@pytest.fixture(scope="module")
def fast():
    script = fast_script()
    traj = script.trajectory(random_wobble(np.random.default_rng(9)))
    ep = realise(SCENE, script, duration=5.0, fps=10.0, imu_rate=200.0, rng=np.random.default_rng(9))
    np.testing.assert_array_equal(traj.poses(ep.times), ep.T_wc)  # same functions as the episode
    return traj, ep


def rk4_between_frames(gyro: np.ndarray, per_frame: int, dt: float) -> np.ndarray:
    """(N-1, 4) xyzw rotation over each frame step from body rates, RK4 on samples k, k+1, k+2."""
    n = len(gyro) // per_frame - 1
    q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    f = lambda q, w: 0.5 * quat_multiply(q, np.concatenate([w, np.zeros((len(w), 1))], 1))
    base = np.arange(n) * per_frame
    for j in range(0, per_frame, 2):
        w0, w1, w2 = gyro[base + j], gyro[base + j + 1], gyro[base + j + 2]
        k1 = f(q, w0)
        k2 = f(q + dt * k1, w1)
        k3 = f(q + dt * k2, w1)
        k4 = f(q + 2 * dt * k3, w2)
        q = q + (2 * dt / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q


def test_analytic_gyro_matches_differences_of_the_rotation(fast):
    traj, ep = fast
    assert np.linalg.norm(ep.gyro, axis=1).max() > 3.0
    numeric = imu.gyro_by_differences(traj.rotation, ep.imu_times, dt=1e-4)
    np.testing.assert_allclose(ep.gyro, numeric, atol=2e-5)


@pytest.mark.parametrize("fps", [10.0, 20.0])
def test_integrated_gyro_reproduces_frame_to_frame_rotations(fps):
    script = fast_script()
    ep = realise(SCENE, script, duration=5.0, fps=fps, imu_rate=200.0, rng=np.random.default_rng(2))
    per_frame = int(200 / fps)
    q = rk4_between_frames(ep.gyro, per_frame, 1 / 200)
    R = ep.T_wc[:, :3, :3]
    rel = np.swapaxes(R[:-1], 1, 2) @ R[1:]
    err = np.degrees(np.linalg.norm(matrix_to_rotvec(np.swapaxes(quat_to_matrix(q), 1, 2) @ rel[:len(q)]), axis=1))
    assert err.max() < 0.01  # requirement: < 0.05 deg per frame step
    assert np.degrees(np.linalg.norm(matrix_to_rotvec(rel), axis=1)).max() > 5  # frames do turn


def test_double_integrated_accel_matches_positions(fast):
    traj, ep = fast
    a_world = np.einsum("mij,mj->mi", traj.rotation(ep.imu_times), ep.accel) + imu.G_WORLD
    p = traj.states(ep.imu_times)[0][:, :3]
    dt, worst = 1 / 200, 0.0
    for start in range(0, len(p) - 200, 100):  # 1 s windows; the unknown start velocity is fitted
        a = a_world[start:start + 201]
        v = np.concatenate([[np.zeros(3)], np.cumsum((a[1:] + a[:-1]) / 2 * dt, 0)])
        d = np.concatenate([[np.zeros(3)], np.cumsum((v[1:] + v[:-1]) / 2 * dt, 0)])
        t = np.arange(201)[:, None] * dt
        resid = p[start:start + 201] - p[start] - d
        v0 = (resid * t).sum(0) / (t * t).sum()
        worst = max(worst, np.abs(resid - v0 * t).max())
    assert worst < 1e-3
    assert np.abs(a_world).max() > 2.0  # it did accelerate


def test_still_camera_reads_gravity_and_no_rotation():
    s = Script(SCENE.grabber)
    pitch = np.radians(30)
    s.start((2.0, 1.0, 1.3), 0.4, pitch, 0.0, env=STILL)
    s.hold(2.0, env=STILL)
    ep = realise(SCENE, s, duration=2.0, fps=10.0, imu_rate=200.0, rng=np.random.default_rng(0))
    np.testing.assert_allclose(ep.gyro, 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(ep.accel, axis=1), imu.GRAVITY, atol=1e-9)
    up = ep.T_wc[0, 2, :3]  # R^T e_z
    np.testing.assert_allclose(ep.accel, np.broadcast_to(imu.GRAVITY * up, ep.accel.shape), atol=1e-9)
    g = imu.gravity_in_camera(ep)
    np.testing.assert_allclose(g, np.broadcast_to([0.0, np.cos(pitch), np.sin(pitch)], g.shape), atol=1e-12)
    np.testing.assert_allclose(g[0], -ep.accel[0] / imu.GRAVITY, atol=1e-12)


def test_frame_orientation_relative_to_start(fast):
    _, ep = fast
    q = imu.frame_orientation_relative_to_start(ep)
    assert q.shape == (len(ep.times), 4)
    np.testing.assert_allclose(q[0], [0, 0, 0, 1.0], atol=1e-12)
    R = ep.T_wc[:, :3, :3]
    np.testing.assert_allclose(quat_to_matrix(q), R[0].T @ R, atol=1e-9)
    assert (np.einsum("ni,ni->n", q[1:], q[:-1]) > 0).all()  # no sign jumps
    np.testing.assert_allclose(np.linalg.norm(imu.gravity_in_camera(ep), axis=1), 1.0, atol=1e-12)


def test_imu_noise_is_off_by_default_and_sized_when_on(fast):
    _, ep = fast
    g, a = imu.add_imu_noise(ep.gyro, ep.accel, np.random.default_rng(0))
    np.testing.assert_array_equal(g, ep.gyro)
    np.testing.assert_array_equal(a, ep.accel)
    g, a = imu.add_imu_noise(ep.gyro, ep.accel, np.random.default_rng(0), gyro_noise=0.01, accel_noise=0.1)
    assert 0.009 < np.std(g - ep.gyro) < 0.011 and 0.09 < np.std(a - ep.accel) < 0.11
