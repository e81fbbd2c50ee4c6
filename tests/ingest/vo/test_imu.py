"""IMU rotations for VO: integrated GYRO, and its reach past the stream's ends."""

from __future__ import annotations

import numpy as np

from playful.geometry import matrix_to_rotvec, rotvec_to_matrix
from playful.ingest.frame_telemetry import IMU_EDGE_S, JoinedTelemetry, Stream
from playful.ingest.vo import imu_rotation_source


def test_integrated_gyro_reaches_past_its_ends_at_the_end_rates():
    # 400 Hz from 12 ms on (karma.mp4's first sample lands there, after its first frame at 0)
    t = 0.012 + np.arange(400) / 400
    rate = np.array([0.1, 0.5, -0.2])  # rad/s, constant: R(a)^T R(b) = exp([rate (b - a)]x) anywhere
    rot = imu_rotation_source(JoinedTelemetry(("made up",), None, Stream(t, np.tile(rate, (400, 1))),
                                              None, None, None))
    for a, b in ((0.1, 0.9), (0.0, 0.5), (t[0] - 0.04, t[0]), (t[-1], t[-1] + 0.04)):
        err = matrix_to_rotvec(rot(a).T @ rot(b) @ rotvec_to_matrix(-rate * (b - a)))
        assert np.linalg.norm(err) < 1e-9, (a, b)
    assert rot(t[0] - IMU_EDGE_S - 0.01) is None and rot(t[-1] + IMU_EDGE_S + 0.01) is None
