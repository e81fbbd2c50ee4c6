"""VO with IMU rotations: accuracy on small synthetic recordings, and the state machine on exact
correspondences (no images: fast) where maps are lost, replaced, time out and wait.

Accuracy bounds are the benchmark's targets (median <= 3 deg, p90 <= 10, < 5 % invalid,
scale <= 0.2); the recording is small (320x240, 6 s, 13 moving steps) so that the tests stay fast.
"""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np

from playful.ingest import IngestConfig, ingest
from playful.ingest.vo import imu_aided
from playful.ingest.vo.frames import State
from tests.ingest.helpers import play_video
from tests.ingest.vo.helpers import ingest_vo, metrics_of, scene_vo, see, step_errors


def test_vo_with_imu_follows_the_true_motion(walk, tmp_path):
    row, frames = ingest_vo(walk, tmp_path)
    assert row.pose_source == "vo+imu"
    m = metrics_of(walk, frames)
    assert m["steps_moving"] >= 10
    assert m["dir_median"] <= 3.0 and m["dir_p90"] <= 10.0, m
    assert m["invalid"] < 0.05 and m["scale_median"] <= 0.2, m
    quality = [q for q in frames["pose_quality"] if q is not None]
    assert len(quality) == sum(frames["pose_valid"]) and all(0 <= q <= 1 for q in quality)


def test_vo_undistorts_a_wide_fisheye(tmp_path):
    """150-degree equidistant fisheye (cv2.fisheye model, k1..k4): points undistorted before geometry."""
    video = play_video(tmp_path / "v", seconds=6, seed=4, env="office", fisheye=True, hfov=150)
    row, frames = ingest_vo(video, tmp_path / "cat")
    m = metrics_of(video, frames)
    assert m["steps_moving"] >= 10 and m["dir_median"] <= 3.0 and m["dir_p90"] <= 10.0, m
    assert m["invalid"] <= 0.1 and m["scale_median"] <= 0.2, m


def test_auto_picks_vo_without_a_sidecar(walk, tmp_path):
    videos = tmp_path / "videos"
    videos.mkdir()
    shutil.copy(walk, videos / walk.name)
    shutil.copy(walk.with_suffix(".intrinsics.json"), videos / (walk.stem + ".intrinsics.json"))
    summary = ingest(IngestConfig(videos=videos, out=tmp_path / "cat", fps=5, size=64, workers=1))
    (row,) = summary.rows
    assert row.status == "ok" and row.pose_source == "vo+imu" and row.poses_valid >= 27
    shutil.copy(walk.with_suffix(".tum"), videos / (walk.stem + ".tum"))  # with a sidecar, auto takes it
    summary = ingest(IngestConfig(videos=videos, out=tmp_path / "cat2", fps=5, size=64, workers=1))
    assert summary.rows[0].pose_source == "sidecar:tum"


def handover(vo, Cs, A, B, end: int) -> None:
    """Frames from centres ``Cs`` (0.2 s apart) seeing points ``A`` (ids 0..) before frame ``end`` and
    ``B`` (new tracks, ids 1000..) from frame ``end - 1`` on: all landmarks leave at once."""
    for i, C in enumerate(Cs):
        ids, X = [], []
        if i < end:
            ids += list(range(len(A)))
            X += [A]
        if i >= end - 1:
            ids += list(range(1000, 1000 + len(B)))
            X += [B]
        see(vo, 0.2 * i, C, ids, np.concatenate(X), True)


def test_a_replaced_map_starts_at_the_last_posed_frame():
    """All landmarks leave the view at once (their tracks end; new tracks began a frame before): the
    map is lost, and the new map starts from the last posed frame, in the same segment, so that the
    step into the frame that lost the map follows the motion."""
    rng = np.random.default_rng(0)
    vo = scene_vo(imu=True)
    A = rng.uniform([-3, -2, 3], [3, 2, 6], (150, 3))
    B = A + [0, 0, 0.2]  # another set of points, new tracks
    Cs = [np.array([0.04 * i, 0.0, 0.0]) for i in range(25)]
    handover(vo, Cs, A, B, 12)
    vo.finish()
    valid, err, length = step_errors(vo, Cs)
    assert vo.maps >= 2 and valid.all() and {f.segment for f in vo.frames} == {0}
    moving = np.arange(len(err)) >= 2  # the first steps wait for the first map
    assert err[moving].max() < 5.0, err
    assert length[12] > 0.5 * np.median(length[moving])  # the step into the frame that lost its map


def test_a_lost_map_relocalises_in_the_same_segment():
    rng = np.random.default_rng(0)
    vo = scene_vo(imu=True)
    A = rng.uniform([-3, -2, 3], [3, 2, 6], (150, 3))
    Cs = [np.array([0.04 * i, 0.0, 0.0]) for i in range(13)]
    handover(vo, Cs, A, A + [0, 0, 0.2], 12)
    assert vo.state is State.RELOCALISING and vo.segment == 0  # frame 12 lost the map and waits
    vo.close()


def test_waiting_frames_keep_a_rotation_pose_when_the_new_map_cannot_place_them():
    """Frames a rotation placed while the map waited (valid, zero steps) stay valid when PnP on the
    map that starts later cannot place them (here they see none of its landmarks: their tracks are
    others than the two views share), and those whose parallax to the first view exceeds
    ``still_px`` are moved along the baseline in proportion to it."""
    rng = np.random.default_rng(1)
    A = rng.uniform([-3, -2, 3], [3, 2, 6], (75, 3))
    X = np.concatenate([A, A * [-1, 1, 1]])  # the same depths mirrored: the same parallax for a sideways step
    Cs = [np.zeros(3)] * 4 + [np.array([0.05 * i, 0, 0]) for i in range(1, 8)]
    vo = scene_vo(imu=True)
    for i, C in enumerate(Cs):
        ids = np.arange(150) if i == 0 else np.arange(75) if i < 7 else np.arange(75, 150)
        see(vo, 0.2 * i, C, ids, X[ids], True)
    track = vo.finish()
    assert vo.maps == 1 and track.valid.all()
    C = track.T_wc[:, :3, 3]
    # the still frames, and frame 4 (parallax under still_px), keep the first view's centre; frames 5
    # and 6 go along the baseline to the second view (7) as far as their parallax says (true: 1/2, 3/4)
    assert np.allclose(C[:5], 0) and np.allclose(C[5:7], np.outer([0.5, 0.75], C[7]), atol=0.02 * C[7, 0])


def test_an_initialisation_that_times_out_goes_on_from_its_latest_placed_frame(monkeypatch):
    """The camera stands still 3.6 s (zero steps a rotation explains), then moves while the two-view
    solution fails until ``init_timeout_s`` has passed (frame 38 waits, the timeout). The initialisation
    goes on from the latest frame a rotation placed (37), not from a fresh first view at the next frame
    (39, at the previous centre: a zero step while the camera moves), so every step from 39 on follows
    the motion; the frames before the new map's first view that kept its centre get poses on the new map."""
    rng = np.random.default_rng(3)
    vo = scene_vo(imu=True)
    X = rng.uniform([-3, -2, 3], [3, 2, 6], (150, 3))
    ids = np.arange(150)
    Cs = [np.zeros(3)] * 36 + [np.array([0.08 * i, 0, 0.02 * i]) for i in range(1, 15)]
    real = imu_aided.translation_known_rotation

    def fails_early(x1, x2, R21, thr, seed=0, iterations=64):
        t, inl = real(x1, x2, R21, thr, seed, iterations)
        return (None, np.zeros(len(x1), bool)) if vo.frames[-1].time < 3.85 else (t, inl)

    monkeypatch.setattr(imu_aided, "translation_known_rotation", fails_early)
    for i, C in enumerate(Cs):
        see(vo, 0.1 * i, C, ids, X, True)
    track = vo.finish()
    assert vo.maps == 1 and not track.valid[38] and track.valid[39:].all()
    C = track.T_wc[:, :3, 3]
    assert np.linalg.norm(C[39] - C[37]) > 0.1 * np.linalg.norm(C[41] - C[40])
    valid, err, length = step_errors(vo, Cs)
    assert err[39:].max() < 5.0 and valid[39:].all(), err[39:]
    # frames 36 and 37 moved too little for a map (zero steps from the rotation-only rule); once the
    # map that starts at 37 exists they see it, and PnP on it places them: their steps follow the motion
    assert err[35:37].max() < 5.0 and np.allclose(C[:36], 0), err[35:37]


def test_a_map_that_starts_after_a_still_stretch_keeps_the_scale():
    """The camera walks, stops (its landmarks leave the view, the map is lost), stands 2 s, walks on at
    the same speed. The new map's baseline prior is the recent speed over the time the camera moved
    (from the waiting frames' parallax), not over the whole wait: steps keep their length."""
    rng = np.random.default_rng(4)
    vo = scene_vo(imu=True)
    A = rng.uniform([-3, -2, 3], [3, 2, 6], (150, 3))
    B = A + [0.0, 0.0, 0.2]
    Cs = [np.array([0.05 * i, 0.0, 0.0]) for i in range(15)] + [np.array([0.7, 0.0, 0.0])] * 10 \
        + [np.array([0.7 + 0.05 * i, 0.0, 0.02 * i]) for i in range(1, 12)]
    handover(vo, Cs, A, B, 15)
    vo.finish()
    valid, err, length = step_errors(vo, Cs)
    true = np.linalg.norm(np.diff(np.array(Cs), axis=0), axis=1)
    assert vo.maps == 2 and valid.all()
    before, after = np.median(length[5:14] / true[5:14]), np.median(length[25:] / true[25:])
    assert 0.8 < after / before < 1.25, (before, after)
    assert err[25:].max() < 5.0 and np.all(length[15:24] == 0)  # the still stretch: zero steps


def test_with_imu_the_compiled_kernels_are_never_loaded(walk):
    """With IMU rotations nothing needs numba's kernels (no bundle adjustment; the centre solver runs in
    numpy), so a GoPro ingest never pays numba's import: a whole recording in a fresh interpreter."""
    script = f"""
import sys
import av
from playful.ingest.calibration import load_calibration
from playful.ingest.frame_telemetry import recording_telemetry
from playful.ingest.imu_rotation import imu_rotation_source
from playful.ingest.vo import VOOptions, make_odometry

video = {str(walk)!r}
vo = make_odometry(load_calibration(video[:-4] + ".intrinsics.json"), VOOptions(),
                   imu_rotation_source(recording_telemetry([video], [0.0])))
with av.open(video) as container:
    for f in container.decode(video=0):
        vo.add(f.to_ndarray(format="gray"), float(f.time))
assert vo.finish().valid.mean() > 0.9 and vo.compiled_solvers is False
print("numba" in sys.modules)
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
