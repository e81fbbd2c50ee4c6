"""Visual odometry: IMU axis convention, accuracy on a small synthetic recording, failures, mask, auto.

Accuracy bounds: with IMU the benchmark's targets (median <= 3 deg, p90 <= 10,
< 5 % invalid, scale <= 0.2; measured here 0.76 / 1.55 deg, 0 %, 0.020). Without
IMU also the benchmark's targets (median <= 5 deg, p90 <= 10, < 5 % invalid, scale
<= 0.2; measured 2.0 / 3.3 deg, 3.3 % (1 of 30 kept frames), 0.015; 1.8 / 3.4 deg
before tracking's local bundle adjustment, 2.4 / 5.4 deg before the refinement knew edge
normals, 4.1 / 15.8 deg before the bundle adjustment).
The recording is small (320x240, 6 s, 13 moving steps, so that the tests stay fast):
its p90 is the second-worst step, so the seed test below also holds the bounds for
other RANSAC draws (every tracked frame, 24 moving steps; seeds 0-7 measured 4.4-7.4
deg p90, 4.9-7.0 before the local bundle adjustment, 6.3-9.5 before the edge normals).
"""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from playful.geometry import matrix_to_rotvec
from playful.ingest import IngestConfig, ingest
from playful.ingest import catalog as cat
from playful.ingest.actions import compute_actions
from playful.ingest.calibration import approximate_camera, load_calibration
from playful.ingest.frame_telemetry import recording_telemetry
from playful.ingest.poses import poses_at
from playful.ingest.trajectories import read_trajectory
from playful.ingest.vo import VisualOdometry, VOOptions, imu_rotation_source
from playful.ingest.vo.metrics import pose_metrics
from tests.ingest.helpers import play_video


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    """One 6 s play recording (seed 4: walks, turns and pauses), 320x240 at 10 fps."""
    return play_video(tmp_path_factory.mktemp("vo_walk"), seconds=6, seed=4, env="office")


def ingest_vo(video, out, **options):
    summary = ingest(IngestConfig(videos=video, out=out, fps=5, size=64, poses="vo", workers=1, **options))
    (row,) = summary.rows
    assert row["status"] == "ok", row["error"]
    return row, pq.read_table(cat.frames_path(out, row["id"])).to_pydict()


def metrics_of(video, frames):
    T = np.tile(np.eye(4), (len(frames["time"]), 1, 1))
    valid = np.array(frames["pose_valid"])
    for i, p in enumerate(frames["pose"]):
        if p is not None:
            from playful.geometry import pose_from_tq

            T[i] = pose_from_tq(np.array(p[:3]), np.array(p[3:]))
    truth = poses_at(read_trajectory(video.with_suffix(".tum"), "tum"), times=np.array(frames["time"]),
                     source_indices=np.array(frames["source_index"]))
    segment = np.array([-1 if s is None else s for s in frames["pose_segment"]])
    return pose_metrics(T, valid, truth.T_wc, truth.valid, segment=segment)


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


def test_vo_with_imu_follows_the_true_motion(walk, tmp_path):
    row, frames = ingest_vo(walk, tmp_path)
    assert row["pose_source"] == "vo+imu"
    m = metrics_of(walk, frames)
    assert m["steps_moving"] >= 10
    assert m["dir_median"] <= 3.0 and m["dir_p90"] <= 10.0, m
    assert m["invalid"] < 0.05 and m["scale_median"] <= 0.2, m
    quality = [q for q in frames["pose_quality"] if q is not None]
    assert len(quality) == sum(frames["pose_valid"]) and all(0 <= q <= 1 for q in quality)


def test_vo_without_imu_follows_the_true_motion(walk, tmp_path):
    row, frames = ingest_vo(walk, tmp_path, vo_imu=False)
    assert row["pose_source"] == "vo"
    m = metrics_of(walk, frames)
    assert m["steps_moving"] >= 10
    assert m["dir_median"] <= 5.0 and m["dir_p90"] <= 10.0, m
    assert m["invalid"] < 0.05 and m["scale_median"] <= 0.2, m


def test_vo_undistorts_a_wide_fisheye(tmp_path):
    """150-degree equidistant fisheye (cv2.fisheye model, k1..k4): points undistorted before geometry."""
    video = play_video(tmp_path / "v", seconds=6, seed=4, env="office", fisheye=True, hfov=150)
    row, frames = ingest_vo(video, tmp_path / "cat")
    m = metrics_of(video, frames)  # measured: 0.5 / 1.3 deg, 3 % invalid, scale 0.008
    assert m["steps_moving"] >= 10 and m["dir_median"] <= 3.0 and m["dir_p90"] <= 10.0, m
    assert m["invalid"] <= 0.1 and m["scale_median"] <= 0.2, m


def test_auto_picks_vo_without_a_sidecar(walk, tmp_path):
    videos = tmp_path / "videos"
    videos.mkdir()
    shutil.copy(walk, videos / walk.name)
    shutil.copy(walk.with_suffix(".intrinsics.json"), videos / (walk.stem + ".intrinsics.json"))
    summary = ingest(IngestConfig(videos=videos, out=tmp_path / "cat", fps=5, size=64, workers=1))
    (row,) = summary.rows
    assert row["status"] == "ok" and row["pose_source"] == "vo+imu" and row["poses_valid"] >= 27
    shutil.copy(walk.with_suffix(".tum"), videos / (walk.stem + ".tum"))  # with a sidecar, auto takes it
    summary = ingest(IngestConfig(videos=videos, out=tmp_path / "cat2", fps=5, size=64, workers=1))
    assert summary.rows[0]["pose_source"] == "sidecar:tum"


def textured(rng, w=320, h=240):
    img = (rng.random((h // 4, w // 4)) * 255).astype(np.uint8)
    return cv2.GaussianBlur(cv2.resize(img, (w * 2, h * 2), interpolation=cv2.INTER_NEAREST), (5, 5), 0)


def test_blank_frames_are_invalid_and_vo_recovers(walk):
    """A white wall in the middle of a recording: those frames invalid, never an exception, then valid again."""
    cam = load_calibration(walk.with_suffix(".intrinsics.json"))
    vo = VisualOdometry(cam, VOOptions())
    big = textured(np.random.default_rng(0))
    t = 0.0
    for i in range(40):
        if 15 <= i < 25:
            frame = np.full((240, 320), 250, np.uint8)
        else:
            frame = np.ascontiguousarray(big[60:300, 40 + 3 * i:360 + 3 * i])  # slides sideways
        vo.add(frame, t)
        t += 0.1
    track = vo.finish()
    assert not track.valid[15:25].any()
    assert track.valid[:15].mean() > 0.8 and track.valid[26:].mean() > 0.8
    assert track.segment[30] != track.segment[5]  # after the failure, a new segment
    T, valid, quality, segment = track.at(track.times)
    seen = np.unique(track.segment[valid])  # numbered 0, 1, ... among these frames
    np.testing.assert_array_equal(segment, np.where(valid, np.searchsorted(seen, track.segment), -1))
    assert segment.max() == len(seen) - 1 >= 1
    actions = compute_actions(T, valid, segment=segment)
    assert not np.any(actions.valid[:-1] & (segment[:-1] != segment[1:]))  # no action spans a failure
    assert np.all(np.isnan(quality[~valid])) and np.all(quality[valid] >= 0)
    # kept frames either side of the failure (the failed ones were not kept): both keep their poses
    kept = track.times[track.valid]
    T, valid, quality, segment = track.at(kept)
    assert valid.all() and segment.max() >= 1
    actions = compute_actions(T, valid, segment=segment)
    across = np.flatnonzero(segment[1:] != segment[:-1])
    assert len(across) and not actions.valid[across].any() and actions.valid[across + 1].all()


def test_another_seed_draws_another_estimate_and_the_same_seed_the_same(walk):
    """``VOOptions.seed`` (what benchmarks/vo_noise.py varies) reaches every RANSAC draw, the VO's own
    and OpenCV's: the same seed gives the same poses, another one other poses, as accurate. (Their
    coordinates need not be comparable: another draw may start a new map, as seed 1 does here.)"""
    import av

    cam = load_calibration(walk.with_suffix(".intrinsics.json"))
    with av.open(str(walk)) as container:
        frames = [(f.to_ndarray(format="gray"), float(f.time)) for f in container.decode(video=0)]
    truth = read_trajectory(walk.with_suffix(".tum"), "tum")
    tracks, figures = [], []
    for seed in (0, 0, 1, 2):
        vo = VisualOdometry(cam, VOOptions(use_imu=False, seed=seed))
        for gray, t in frames:
            vo.add(gray, t)
        track = vo.finish()
        true = poses_at(truth, times=track.times, source_indices=np.zeros(len(track.times), int))
        tracks.append(track)
        figures.append(pose_metrics(track.T_wc, track.valid, true.T_wc, true.valid, segment=track.segment))
    first, again = tracks[:2]
    np.testing.assert_array_equal(first.T_wc, again.T_wc)
    np.testing.assert_array_equal(first.valid, again.valid)
    for track, m in zip(tracks[2:], figures[2:]):
        assert not np.array_equal(track.T_wc, first.T_wc)
        assert track.valid.mean() > 0.9 and m["dir_median"] <= 5.0 and m["dir_p90"] <= 10.0, m


def test_no_feature_is_tracked_inside_the_grabber_mask():
    cam = approximate_camera(320, 240)
    vo = VisualOdometry(cam, VOOptions(mask=(0.25, 0.5, 0.75, 1.0)))
    img = textured(np.random.default_rng(1))[:240, :320].copy()
    vo.add(img, 0.0)
    vo.add(np.roll(img, 2, axis=1), 0.1)
    x, y = vo.tracker.pts[:, 0], vo.tracker.pts[:, 1]
    assert len(x) > 50
    assert not np.any((x >= 80) & (x < 240) & (y >= 120))
    unmasked = VisualOdometry(cam, VOOptions(mask=None))
    unmasked.add(img, 0.0)
    assert np.any((unmasked.tracker.pts[:, 0] >= 80) & (unmasked.tracker.pts[:, 0] < 240) & (unmasked.tracker.pts[:, 1] >= 120))


def test_real_stabilised_video_turns_with_cori_times_iori(gopro_dir, tmp_path):
    """max-heromode.mp4 is stabilised: vision-only rotation deltas follow the image, CORI x IORI, not CORI."""
    from playful.geometry import quat_slerp, quat_to_matrix, rotvec_to_matrix
    from playful.ingest.frame_telemetry import sample
    from playful.ingest.vo import image_orientation

    video = tmp_path / "max-heromode.mp4"
    shutil.copy(gopro_dir / "max-heromode.mp4", video)
    row, frames = ingest_vo(video, tmp_path / "cat", vo_imu=False)
    assert row["pose_source"] == "vo" and sum(frames["pose_valid"]) >= 0.9 * row["frames_kept"]
    times = np.array(frames["time"])
    joined = recording_telemetry([video], [0.0])
    ok = np.array(frames["action_valid"], bool)[:-1]
    vo = rotvec_to_matrix(np.array([r for r, v in zip(frames["rot_delta"][:-1], ok) if v]))
    errors = {}
    for name, stream in (("CORI", joined.orientation), ("image", image_orientation([video], [0.0], joined))):
        R = quat_to_matrix(sample(stream, times, quat_slerp, width=4))
        delta = np.einsum("nji,njk->nik", R[:-1], R[1:])[ok]
        errors[name] = np.median(angle_deg(np.einsum("nji,njk->nik", vo, delta)))
    assert errors["image"] < 0.3 and errors["CORI"] > 1.0, errors  # measured 0.10 and 1.6 deg


# ---- the state machine on exact synthetic correspondences (no images: fast) --------------------------

def _scene_vo(imu: bool):
    cam = approximate_camera(320, 240)
    return VisualOdometry(cam, VOOptions(mask=None, use_imu=imu), (lambda t: np.eye(3)) if imu else None)


def _feed(vo, t, C, ids, X, imu: bool):
    """One frame seeing points ``X`` (ids ``ids``) from centre ``C``, camera axes = world axes."""
    from playful.ingest.vo.odometry import _Frame

    Y = X - C
    xn = Y[:, :2] / Y[:, 2:3]
    fr = _Frame(float(t), np.asarray(ids, np.int64), xn, np.eye(3) if imu else None, segment=vo.segment)
    vo.frames.append(fr)
    vo._step(fr)
    return fr


def _step_errors(vo, Cs):
    est = np.array([f.C if f.valid else np.full(3, np.nan) for f in vo.frames])
    valid = np.array([f.valid for f in vo.frames])
    a, b = np.diff(est, axis=0), np.diff(np.asarray(Cs), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.sum(a * b, 1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    return valid, np.degrees(np.arccos(np.clip(np.nan_to_num(cos, nan=-1.0), -1, 1))), np.linalg.norm(a, axis=1)


def _feed_handover(vo, Cs, A, B, end: int) -> None:
    """Frames from centres ``Cs`` (0.2 s apart, with IMU) seeing points ``A`` (ids 0..) before frame
    ``end`` and ``B`` (new tracks, ids 1000..) from frame ``end - 1`` on: all landmarks leave at once."""
    for i, C in enumerate(Cs):
        ids, X = [], []
        if i < end:
            ids += list(range(len(A))); X += [A]
        if i >= end - 1:
            ids += list(range(1000, 1000 + len(B))); X += [B]
        _feed(vo, 0.2 * i, C, ids, np.concatenate(X), True)


def test_a_replaced_map_starts_at_the_last_posed_frame():
    """With IMU, all landmarks leave the view at once (their tracks end; new tracks began a frame
    before): the new map starts from the last posed frame, so the step into the frame that lost
    the map follows the motion (it used to be a zero step: a first view at the previous centre)."""
    rng = np.random.default_rng(0)
    vo = _scene_vo(True)
    A = rng.uniform([-3, -2, 3], [3, 2, 6], (150, 3))
    B = A + [0, 0, 0.2]  # another set of points, new tracks
    Cs = [np.array([0.04 * i, 0.0, 0.0]) for i in range(25)]
    _feed_handover(vo, Cs, A, B, 12)
    vo.finish()
    valid, err, length = _step_errors(vo, Cs)
    assert vo.maps >= 2 and valid.all()
    moving = np.arange(len(err)) >= 2  # the first steps wait for the first map
    assert err[moving].max() < 5.0, err
    assert length[12] > 0.5 * np.median(length[moving])  # the step into the frame that lost its map


def test_waiting_frames_keep_a_rotation_pose_when_the_new_map_cannot_place_them(monkeypatch):
    """Frames a rotation placed while the map waited (valid, zero steps) stay valid when PnP on the
    map that starts later fails for them, instead of turning invalid; with IMU those whose parallax
    to the first view exceeds STILL_PX are moved along the baseline in proportion to it."""
    rng = np.random.default_rng(1)
    vo = _scene_vo(True)
    X = rng.uniform([-3, -2, 3], [3, 2, 6], (150, 3))
    ids = np.arange(150)
    Cs = [np.zeros(3)] * 4 + [np.array([0.05 * i, 0, 0]) for i in range(1, 8)]
    real = vo._localise

    def pending_fails(fr, keyframes=True, prev=None):
        if not keyframes:  # a waiting frame placed on the new map: PnP finds no solution
            fr.valid = False
            return None
        return real(fr, keyframes, prev)

    monkeypatch.setattr(vo, "_localise", pending_fails)
    for i, C in enumerate(Cs):
        _feed(vo, 0.2 * i, C, ids, X, True)
    track = vo.finish()
    assert vo.maps == 1 and track.valid.all()
    C = track.T_wc[:, :3, 3]
    # the still frames, and frame 4 (parallax under STILL_PX), keep the first view's centre; frames 5
    # and 6 go along the baseline to the second view (7) as far as their parallax says (true: 1/2, 3/4)
    assert np.allclose(C[:5], 0) and np.allclose(C[5:7], np.outer([0.5, 0.75], C[7]), atol=0.02 * C[7, 0])



def test_an_initialisation_that_times_out_goes_on_from_its_latest_placed_frame(monkeypatch):
    """With IMU: the camera stands still 3.6 s (zero steps a rotation explains), then moves while the
    two-view solution fails until INIT_TIMEOUT_S has passed (frame 38 waits, the timeout). The
    initialisation goes on from the latest frame a rotation placed (37), not from a fresh first view
    at the next frame (39, at the previous centre: a zero step while the camera moves), so every step
    from 39 on follows the motion; the frames before the new map's first view that kept its centre
    get poses on the new map."""
    import playful.ingest.vo.odometry as od

    rng = np.random.default_rng(3)
    vo = _scene_vo(True)
    X = rng.uniform([-3, -2, 3], [3, 2, 6], (150, 3))
    ids = np.arange(150)
    Cs = [np.zeros(3)] * 36 + [np.array([0.08 * i, 0, 0.02 * i]) for i in range(1, 15)]
    real = od.translation_known_rotation

    def fails_early(x1, x2, R21, thr, seed=0):
        t, inl = real(x1, x2, R21, thr, seed)
        return (None, np.zeros(len(x1), bool)) if vo.frames[-1].time < 3.85 else (t, inl)

    monkeypatch.setattr(od, "translation_known_rotation", fails_early)
    for i, C in enumerate(Cs):
        _feed(vo, 0.1 * i, C, ids, X, True)
    track = vo.finish()
    assert vo.maps == 1 and not track.valid[38] and track.valid[39:].all()
    C = track.T_wc[:, :3, 3]
    assert np.linalg.norm(C[39] - C[37]) > 0.1 * np.linalg.norm(C[41] - C[40])
    valid, err, length = _step_errors(vo, Cs)
    assert err[39:].max() < 5.0 and valid[39:].all(), err[39:]
    # frames 36 and 37 moved too little for a map (zero steps from the rotation-only rule); once the
    # map that starts at 37 exists they see it, and PnP on it places them: their steps follow the motion
    assert err[35:37].max() < 5.0 and np.allclose(C[:36], 0), err[35:37]


def test_a_map_that_starts_after_a_still_stretch_keeps_the_scale():
    """With IMU: the camera walks, stops (its landmarks leave the view, the map is lost), stands 2 s,
    walks on at the same speed. The new map's baseline prior is the recent speed over the time the
    camera moved (from the waiting frames' parallax), not over the whole wait: steps keep their length
    (it used to be 1.8x, the speed prior over 2 s split with the scene-distance prior)."""
    rng = np.random.default_rng(4)
    vo = _scene_vo(True)
    A = rng.uniform([-3, -2, 3], [3, 2, 6], (150, 3))
    B = A + [0.0, 0.0, 0.2]
    Cs = [np.array([0.05 * i, 0.0, 0.0]) for i in range(15)] + [np.array([0.7, 0.0, 0.0])] * 10 \
        + [np.array([0.7 + 0.05 * i, 0.0, 0.02 * i]) for i in range(1, 12)]
    _feed_handover(vo, Cs, A, B, 15)
    vo.finish()
    valid, err, length = _step_errors(vo, Cs)
    true = np.linalg.norm(np.diff(np.array(Cs), axis=0), axis=1)
    assert vo.maps == 2 and valid.all()
    before, after = np.median(length[5:14] / true[5:14]), np.median(length[25:] / true[25:])
    assert 0.8 < after / before < 1.25, (before, after)
    assert err[25:].max() < 5.0 and np.all(length[15:24] == 0)  # the still stretch: zero steps
