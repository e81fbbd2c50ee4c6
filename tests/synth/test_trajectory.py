"""Continuous-time tracks, trajectories and their sampling (playful.synth.trajectory)."""

from __future__ import annotations

import numpy as np

from playful.synth.trajectory import QuinticTrack


def test_quintic_track_interpolates_keys_with_continuous_acceleration():
    t, p, v = [0.0, 0.7, 1.5, 3.0], [[0.0], [1.0], [0.5], [2.0]], [[0.0], [0.8], [-0.3], [0.0]]
    track = QuinticTrack.through(t, p, v)
    np.testing.assert_allclose(track(np.array(t))[:, 0], [0.0, 1.0, 0.5, 2.0], atol=1e-12)
    np.testing.assert_allclose(track(np.array(t), 1)[:, 0], [0.0, 0.8, -0.3, 0.0], atol=1e-12)
    eps = 1e-7
    for knot in t[1:-1]:  # zero acceleration on both sides of every key: C2
        np.testing.assert_allclose(track(np.array([knot - eps, knot + eps]), 2)[:, 0], 0.0, atol=1e-4)
    s = np.linspace(0.1, 2.9, 50)
    np.testing.assert_allclose(track(s, 1)[:, 0], (track(s + 1e-6) - track(s - 1e-6))[:, 0] / 2e-6, atol=1e-6)
    np.testing.assert_allclose(track(np.array([-1.0, 9.0]))[:, 0], [0.0, 2.0])  # held outside
