"""VO on a real GoPro file with only GYRO (HERO5 on the Karma drone): every kept frame posed, turning with GYRO."""

from __future__ import annotations

import shutil

import numpy as np
import pyarrow.parquet as pq

from playful.geometry import matrix_to_rotvec, rotvec_to_matrix
from playful.ingest import IngestConfig, ingest
from playful.ingest import catalog as cat
from playful.ingest.frame_telemetry import recording_telemetry
from playful.ingest.vo import imu_rotation_source


def test_karma_is_labelled_with_gyro_rotations(gopro_dir, tmp_path):
    video = tmp_path / "videos" / "karma.mp4"
    video.parent.mkdir()
    shutil.copy(gopro_dir / "karma.mp4", video)
    summary = ingest(IngestConfig(videos=video.parent, out=tmp_path / "cat", fps=5, size=64, workers=1))  # auto
    (row,) = summary.rows
    assert row["status"] == "ok" and row["pose_source"] == "vo+imu"
    assert (row["frames_kept"], row["poses_valid"]) == (61, 61)
    frames = pq.read_table(cat.frames_path(tmp_path / "cat", row["id"])).to_pydict()
    assert sum(frames["action_valid"]) >= 58
    # each step turns by what GYRO integrates to between the two kept frames (no CORI in this file;
    # the last payload's samples are sparse, and where GYRO has a gap VO goes without it)
    rot = imu_rotation_source(recording_telemetry([video], [0.0]))
    times, checked = frames["time"], 0
    for i, delta in enumerate(frames["rot_delta"][:-1]):
        R0, R1 = rot(times[i]), rot(times[i + 1])
        if delta is None or R0 is None or R1 is None:
            continue
        err = np.degrees(np.linalg.norm(matrix_to_rotvec(rotvec_to_matrix(np.array(delta)).T @ R0.T @ R1)))
        assert err < 1e-3, (i, err)
        checked += 1
    assert checked >= 55
