"""Episodes by kind: the public entry point make_episode (playful.synth.motion)."""

from __future__ import annotations


import numpy as np
import pytest

from playful.synth.motion import make_episode
from playful.synth.trajectory import PHASES
from tests.synth.helpers import room_scene


def test_unknown_kind_and_bad_rates_are_rejected():
    with pytest.raises(ValueError, match="play, push, stack"):
        make_episode(room_scene(), "dance", seconds=5, fps=10, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="fps"):
        make_episode(room_scene(), "play", seconds=5, fps=0, rng=np.random.default_rng(0))


def test_play_episode_layout_and_determinism():
    scene = room_scene()
    ep = make_episode(scene, "play", seconds=30.0, fps=10.0, rng=np.random.default_rng(3))
    again = make_episode(scene, "play", seconds=30.0, fps=10.0, rng=np.random.default_rng(3))
    other = make_episode(scene, "play", seconds=30.0, fps=10.0, rng=np.random.default_rng(4))
    assert ep.T_wc.shape == (300, 4, 4) and ep.object_poses.shape == (300, 2, 4, 4)
    np.testing.assert_array_equal(ep.times, np.arange(300) / 10.0)
    np.testing.assert_array_equal(ep.imu_times, np.arange(6000) / 200.0)
    assert ep.gyro.shape == ep.accel.shape == (6000, 3) and ep.duration == 30.0
    R = ep.T_wc[:, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    assert ep.phases[0][0] == 0.0 and all(a[0] < b[0] for a, b in zip(ep.phases, ep.phases[1:]))
    assert {label for _, label in ep.phases} <= set(PHASES)
    np.testing.assert_array_equal(ep.T_wc, again.T_wc)
    np.testing.assert_array_equal(ep.gyro, again.gyro)
    assert np.abs(ep.T_wc - other.T_wc).max() > 0.5


def test_a_ten_minute_play_episode_has_every_frame_and_imu_sample():
    # Its cost is part of benchmarks/synth.py's full synth path; a test only checks the sizes.
    ep = make_episode(room_scene(), "play", seconds=600.0, fps=10.0, rng=np.random.default_rng(0))
    assert len(ep.times) == 6000 and len(ep.imu_times) == 120000
    assert np.all(np.isfinite(ep.T_wc[:, :3, 3]))
