"""VO on a real GoPro file with only GYRO (HERO5 on the Karma drone): every kept frame posed, turning with GYRO."""

from __future__ import annotations

import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from playful.geometry import matrix_to_rotvec, rotvec_to_matrix
from playful.ingest import IngestConfig, ingest
from playful.ingest import catalog as cat
from playful.ingest.frame_telemetry import recording_telemetry
from playful.ingest.imu_rotation import imu_rotation_source


def test_karma_is_labelled_with_gyro_rotations(gopro_dir, tmp_path):
    video = tmp_path / "videos" / "karma.mp4"
    video.parent.mkdir()
    shutil.copy(gopro_dir / "karma.mp4", video)
    summary = ingest(IngestConfig(videos=video.parent, out=tmp_path / "cat", fps=5, size=64, workers=1))  # auto
    (row,) = summary.rows
    assert row.status == "ok" and row.pose_source == "vo+imu"
    assert (row.frames_kept, row.poses_valid) == (61, 61)
    assert not row.warnings  # the approximate GoPro Wide lens fits: no lens warning
    frames = pq.read_table(cat.frames_path(tmp_path / "cat", row.id)).to_pydict()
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


def _flow_residual(path, lags):
    """Mean over the most-turning frame pairs of the median distance (px) between KLT's flow and the
    flow the IMU rotation predicts, with the IMU times moved by each lag: least where they are in sync."""
    import av
    import cv2

    from playful.ingest.calibration import camera_for
    from playful.ingest.imu_rotation import image_orientation
    from playful.ingest.vo.solvers import bearing

    joined = recording_telemetry([path], [0.0])
    rot = imu_rotation_source(joined, image_orientation([path], [0.0], joined))
    frames = []
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        for f in c.decode(s):
            g = f.to_ndarray(format="gray")
            frames.append((float(f.pts * s.time_base), cv2.resize(g, (g.shape[1] // 2, g.shape[0] // 2),
                                                                  interpolation=cv2.INTER_AREA)))
    h, w = frames[0][1].shape
    cam = camera_for([path], 2 * w, 2 * h, None).scaled(w, h)
    pairs = []
    for (t0, a), (t1, b) in zip(frames[:-1], frames[1:]):
        p0 = cv2.goodFeaturesToTrack(a, 300, 0.01, 8)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, winSize=(15, 15), maxLevel=3)
        ok = st.ravel() == 1
        R0, R1 = rot(t0), rot(t1)
        turn = 0.0 if R0 is None or R1 is None else np.linalg.norm(matrix_to_rotvec(R1.T @ R0))
        pairs.append((turn, t0, t1, cam.normalise(p0.reshape(-1, 2)[ok]), cam.normalise(p1.reshape(-1, 2)[ok])))
    cut = np.percentile([p[0] for p in pairs], 70)
    out = []
    for lag in lags:
        errs = []
        for turn, t0, t1, x0, x1 in pairs:
            R0, R1 = rot(t0 + lag), rot(t1 + lag)
            if turn < cut or R0 is None or R1 is None:
                continue
            y = bearing(x0) @ (R1.T @ R0).T
            errs.append(np.median(np.linalg.norm(y[:, :2] / y[:, 2:3] - x1, axis=1)) * cam.focal)
        out.append(float(np.mean(errs)))
    return np.array(out)


@pytest.mark.slow
def test_imu_rotations_are_in_time_with_the_video(gopro_dir):
    lags = np.arange(-0.15, 0.151, 0.03)
    # the MAX file times its IMU by STMP: in sync, the method's check
    mx = _flow_residual(gopro_dir / "max-heromode.mp4", lags)
    assert abs(lags[np.argmin(mx)]) < 0.02, dict(zip(lags.round(2), mx.round(3)))
    # the HERO5 file has no STMP: the first-sample fit, its short last payload cut (the reference's
    # stretched one put these times 0.15 s early, and the best lag at -0.12 s)
    karma = _flow_residual(gopro_dir / "karma.mp4", lags)
    assert abs(lags[np.argmin(karma)]) <= 0.09, dict(zip(lags.round(2), karma.round(3)))
    assert karma[np.argmin(abs(lags))] < karma[0] - 0.1, dict(zip(lags.round(2), karma.round(3)))
