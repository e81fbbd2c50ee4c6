"""pose_metrics against trajectories whose errors are known by construction."""

import numpy as np
import pytest

from playful.ingest.vo.metrics import pose_metrics


def track(centres: np.ndarray) -> np.ndarray:
    """Camera-to-world poses with identity rotation at the given (N, 3) centres."""
    T = np.tile(np.eye(4), (len(centres), 1, 1))
    T[:, :3, 3] = centres
    return T


def test_direction_and_step_length_of_each_moving_step():
    # truth: steps of 5, 30 and 20 mm along x, then one of 4 mm (under the 1 cm "moving" bar)
    truth = track(np.cumsum([[0, 0, 0], [0.005, 0, 0], [0.03, 0, 0], [0.02, 0, 0], [0.004, 0, 0]], axis=0))
    # estimate at half the scale; its first moving step turned by 30 deg in the x-y plane, the second exact
    a = np.radians(30)
    est_steps = [[0, 0, 0], [0.0025, 0, 0], [0.015 * np.cos(a), 0.015 * np.sin(a), 0], [0.01, 0, 0], [0.002, 0, 0]]
    est = track(np.cumsum(est_steps, axis=0))
    ones = np.ones(5, bool)
    m = pose_metrics(est, ones, truth, ones, moving=0.01)
    assert m["steps_moving"] == 2
    np.testing.assert_allclose(m["dir_errors"], [30.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(m["step_lengths"], [0.03, 0.02])
    np.testing.assert_allclose(m["scale_errors"], [0.0, 0.0], atol=1e-12)  # one scale (2) fits both
    assert m["dir_median"] == pytest.approx(15.0)
    assert m["invalid"] == 0.0


def test_invalid_frames_and_segment_boundaries_drop_steps():
    truth = track(np.cumsum([[0, 0, 0]] + [[0.05, 0, 0]] * 5, axis=0))
    est = truth.copy()
    valid = np.array([1, 1, 0, 1, 1, 1], bool)
    segment = np.array([0, 0, -1, 1, 1, 2])
    m = pose_metrics(est, valid, truth, np.ones(6, bool), segment=segment)
    # steps 0-1 and 3-4 remain: 1-2 and 2-3 touch the invalid frame, 4-5 crosses segments
    assert m["steps_moving"] == 2
    np.testing.assert_allclose(m["step_lengths"], [0.05, 0.05])
    np.testing.assert_allclose(m["dir_errors"], [0.0, 0.0], atol=1e-6)
    assert m["invalid"] == pytest.approx(1 / 6)


def test_an_estimated_zero_step_counts_as_the_worst_direction():
    truth = track(np.cumsum([[0, 0, 0], [0.05, 0, 0], [0.05, 0, 0], [0.05, 0, 0]], axis=0))
    est = track(np.cumsum([[0, 0, 0], [0.05, 0, 0], [0, 0, 0], [0.05, 0, 0]], axis=0))
    ones = np.ones(4, bool)
    m = pose_metrics(est, ones, truth, ones)
    np.testing.assert_allclose(m["dir_errors"], [0.0, 180.0, 0.0], atol=1e-6)
