"""IMU rotations for VO: the axis convention against the true camera, integrated GYRO and its reach past
the stream's ends."""

from __future__ import annotations

import numpy as np

from playful.geometry import matrix_to_rotvec, rotvec_to_matrix
from playful.ingest.frame_telemetry import IMU_EDGE_S, JoinedTelemetry, Stream, recording_telemetry
from playful.ingest.trajectories import read_trajectory
from playful.ingest.imu_rotation import imu_rotation_source


def angle_deg(R):
    return np.degrees(np.linalg.norm(matrix_to_rotvec(R), axis=-1))


def test_imu_rotation_convention_matches_the_true_camera(walk):
    """CORI (conjugated, camera_axes) and integrated GYRO give the true camera-to-world rotation deltas."""
    truth = read_trajectory(walk.with_suffix(".tum"), "tum")
    joined = recording_telemetry([walk], [0.0])
    R_true = truth.T_wc[:, :3, :3]
    true_rel = np.einsum("ji,njk->nik", R_true[0], R_true)  # R_wc(0)^T R_wc(t)
    assert angle_deg(true_rel).max() > 30  # the camera really turns
    for name, j in (("CORI", joined), ("GYRO", type(joined)(joined.sources, joined.accel, joined.gyro, None,
                                                              joined.gravity, joined.camera_model))):
        rot = imu_rotation_source(j)
        R = np.array([rot(t) for t in truth.times])
        rel = np.einsum("ji,njk->nik", R[0], R)
        err = angle_deg(np.einsum("nji,njk->nik", rel, true_rel))
        assert err.max() < (0.5 if name == "CORI" else 2.0), name
        # the other reading (CORI as camera-to-world, i.e. not conjugated) would be far off
        wrong = np.transpose(rel, (0, 2, 1))  # CORI read unconjugated: the inverse delta
        assert angle_deg(np.einsum("nji,njk->nik", wrong, true_rel)).max() > 5 * max(err.max(), 0.5), name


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
