"""The VO state machine over a whole recording: what it freezes stays frozen, tracks are let go, and the
refinement on its thread gives what it gives inline."""

from __future__ import annotations

import dataclasses
import time
from functools import partialmethod

import av
import numpy as np
import pytest

from playful.ingest.calibration import load_calibration
from playful.ingest.frame_telemetry import recording_telemetry
from playful.ingest.vo import (
    VisualOdometry,
    VOOptions,
    imu_rotation_source,
    odometry,
    refine,
)
from playful.ingest.vo.bundle import rotvec_to_matrix
from tests.ingest.helpers import play_video


@pytest.fixture(scope="module")
def long_walk(tmp_path_factory):
    """A 20 s play recording (320x240, 10 fps: 200 frames; windows of the refinement at 0, 45, 90 and
    135) with a white wall for 1 s (frames 90-99: a failure and a new segment) and a camera that stands
    still for 4 s (frame 150 again until 189: no keyframe meanwhile, the last one falls far behind)."""
    video = play_video(tmp_path_factory.mktemp("vo_long"), seconds=20, seed=4, env="office")
    with av.open(str(video)) as container:
        frames = [(f.to_ndarray(format="gray"), float(f.time)) for f in container.decode(video=0)]
    for i in range(90, 100):
        frames[i] = (np.full_like(frames[i][0], 250), frames[i][1])
    for i in range(151, 190):
        frames[i] = (frames[150][0], frames[i][1])
    cam = load_calibration(video.with_suffix(".intrinsics.json"))
    return cam, frames, imu_rotation_source(recording_telemetry([video], [0.0]))


def run(long_walk, imu: bool, each=None) -> VisualOdometry:
    cam, frames, rotation = long_walk
    vo = VisualOdometry(cam, VOOptions(use_imu=imu), rotation if imu else None)
    for gray, t in frames:
        vo.add(gray, t)
        if each is not None:
            each(vo)
    return vo


def frozen_states(long_walk, imu: bool, scramble: bool) -> tuple[dict, VisualOdometry]:
    """Each frame's (R, C, valid, segment) when it froze; ``scramble``: its pose then made absurd."""
    seen: dict[int, tuple] = {}

    def record(vo):
        frozen = vo._frozen()
        for f in vo.frames[len(seen):frozen]:
            seen[f.index] = (None if f.R is None else f.R.copy(), None if f.C is None else f.C.copy(),
                             f.valid, f.segment)
            if scramble and f.R is not None:
                f.R, f.C = f.R[::-1].copy(), f.C + 1000.0
        vo._frozen_to = frozen

    vo = run(long_walk, imu, record)
    vo.finish()
    return seen, vo


@pytest.mark.parametrize("imu", [True, False])
def test_frozen_frames_are_never_changed_nor_read_again(long_walk, imu, monkeypatch):
    """What the refinement's thread (and the release of tracks) rely on: once a frame is below
    ``_frozen``, tracking neither changes its pose, validity or segment again, nor reads its pose:
    poses made absurd as they freeze stay so, and every later frame gets the pose it gets without
    that. Failures, a new segment and a long still stretch included. (The refinement, which does
    change frozen poses, is held back here.)"""
    monkeypatch.setattr(refine.Refinement, "_take", lambda self: None)
    monkeypatch.setattr(odometry.VisualOdometry, "_settle", lambda self: None)  # keep every track
    plain, _ = frozen_states(long_walk, imu, scramble=False)
    scrambled, vo = frozen_states(long_walk, imu, scramble=True)
    assert len(plain) > 150 and len({f.segment for f in vo.frames}) >= 2  # frozen as it went; a failure
    assert plain.keys() == scrambled.keys()
    for i, (R, C, valid, segment) in plain.items():
        f, (R2, C2, _, _) = vo.frames[i], scrambled[i]
        assert (f.valid, f.segment) == (valid, segment) == scrambled[i][2:], i
        if R is None:
            assert R2 is None and f.R is None, i
            continue
        np.testing.assert_array_equal(R2, R, err_msg=str(i))  # its pose when it froze: as without scrambling
        np.testing.assert_array_equal(C2, C, err_msg=str(i))
        np.testing.assert_array_equal(f.R, R[::-1], err_msg=str(i))  # and nothing changed it since
        np.testing.assert_array_equal(f.C, C + 1000.0, err_msg=str(i))


@pytest.mark.parametrize("imu", [True, False])
def test_tracks_are_let_go_as_the_recording_goes(long_walk, imu):
    """Memory stays bounded: frames behind the tracking (and, without IMU, behind the refinement's next
    window) drop their tracks; the poses are still there."""
    held = []
    vo = run(long_walk, imu, lambda vo: held.append(sum(f.ids is not None for f in vo.frames)))
    track = vo.finish()
    limit = odometry.RELOCALISE_FRAMES + 20 + (0 if imu else refine.BA_WINDOW)
    assert max(held) <= limit and held[-1] < 0.5 * len(vo.frames), (max(held), limit)
    assert track.valid[:85].mean() > 0.9 and track.valid[110:].mean() > 0.9


@pytest.mark.parametrize("delay", [0.0, 0.03])
def test_the_refinement_thread_gives_the_poses_it_gives_inline(long_walk, monkeypatch, delay):
    """Without IMU, windows are adjusted on a worker thread while tracking goes on (and adjusts its
    latest frames itself): the poses are those of adjusting each window as it is taken, to the bit,
    whatever the thread's timing (``delay``: the worker starts each window up to that late)."""
    import random

    tracks, original, local = [], refine.Refinement.__init__, []
    adjust, window = odometry.VisualOdometry._local_adjust, refine.Refinement._adjust
    late = random.Random(0)
    monkeypatch.setattr(odometry.VisualOdometry, "_local_adjust", lambda vo, fr: (local.append(fr), adjust(vo, fr)))
    monkeypatch.setattr(refine.Refinement, "_adjust",
                        lambda self, w: (time.sleep(late.uniform(0, delay)) if self._pool else None, window(self, w)))
    for threaded in (True, False):
        monkeypatch.setattr(refine.Refinement, "__init__", partialmethod(original, threaded=threaded))
        tracks.append(run(long_walk, imu=False).finish())
    assert len(local) > 30  # 20 a run: every LOCAL_BA_EVERY localised frames where a map has enough of them
    np.testing.assert_array_equal(tracks[0].T_wc, tracks[1].T_wc)
    np.testing.assert_array_equal(tracks[0].valid, tracks[1].valid)


def blas_threads() -> set[int]:
    from threadpoolctl import threadpool_info

    return {d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"}


def test_without_imu_blas_has_one_thread_from_start_to_finish(long_walk, monkeypatch):
    """The refinement's thread and tracking adjust at once, so the BLAS thread count must stay put
    while a VO runs (OpenBLAS sums otherwise at another count): one thread from the VO's start to
    its finish, in the refinement's thread too (threadpoolctl lets only the thread that set a
    limit change it; a limit around each adjustment did nothing in the other thread), and the
    threads given back after. With IMU nothing is adjusted and BLAS is left as it is."""
    import threading

    from threadpoolctl import threadpool_limits

    seen, inner = [], refine._adjust_window

    def adjust(*args):
        seen.append((threading.current_thread().name, blas_threads()))
        return inner(*args)

    monkeypatch.setattr(refine, "_adjust_window", adjust)
    with threadpool_limits(2, user_api="blas"):
        if blas_threads() != {2}:
            pytest.skip("BLAS cannot have two threads here")
        vo = run(long_walk, imu=False)
        during = blas_threads()
        vo.finish()
        after = blas_threads()
        with_imu = run(long_walk, imu=True)
        during_imu = blas_threads()
        with_imu.finish()
    threads = {name.split("_")[0] for name, _ in seen}
    assert (during, after, during_imu) == ({1}, {2}, {2})
    assert threads == {"MainThread", "playful-ba"} and all(b == {1} for _, b in seen)


def test_the_last_keyframe_and_a_first_view_are_never_frozen():
    """Tracking reads their poses for as long as they stay what they are, however far behind: the
    frozen frames end ``RELOCALISE_FRAMES`` before the earliest of them and of the latest valid frame."""
    from playful.ingest.calibration import approximate_camera

    vo = VisualOdometry(approximate_camera(320, 240), VOOptions(use_imu=False))
    for i in range(200):
        vo.frames.append(odometry._Frame(0.1 * i, np.zeros(0, np.int64), np.zeros((0, 2)), None, valid=True,
                                         index=i))
    margin = odometry.RELOCALISE_FRAMES + 1
    assert vo._frozen() == 199 - margin
    vo.kf = vo.frames[120]
    assert vo._frozen() == 120 - margin
    vo.init_frame = vo.frames[100]
    assert vo._frozen() == 100 - margin
    vo.kf = vo.init_frame = None
    for f in vo.frames[150:]:
        f.valid = False  # a failure: the latest valid frame (149) is where a new map may start
    assert vo._frozen() == 149 - margin
    vo._frozen_to = 140
    assert vo._frozen() == 140  # it never goes back
    for i in range(200, 400):  # a long failure: nothing more freezes (and each call stays short)
        vo.frames.append(odometry._Frame(0.1 * i, np.zeros(0, np.int64), np.zeros((0, 2)), None, index=i))
    assert vo._frozen() == 140
    vo.close()


def test_a_track_given_up_before_its_end_leaves_no_thread(long_walk):
    """A recording that fails mid-decode closes its VO without finishing it: the refinement's worker,
    which has taken windows by then, ends with it."""
    import threading

    cam, frames, _ = long_walk
    vo = VisualOdometry(cam, VOOptions(use_imu=False))
    for gray, t in frames[:150]:
        vo.add(gray, t)
    assert vo.refinement.released >= 45  # windows were taken, so the worker ran
    vo.close()
    assert not [t for t in threading.enumerate() if t.name.startswith("playful-ba")]


def test_a_window_that_fails_on_the_worker_raises_in_the_tracking_thread(long_walk, monkeypatch):
    """...at the next frame or at the end, and closing the VO afterwards raises nothing."""
    import threading

    def broken(*args, **kwargs):
        raise RuntimeError("bundle adjustment fell over")

    monkeypatch.setattr(refine, "adjust_window", broken)
    cam, frames, _ = long_walk
    vo = VisualOdometry(cam, VOOptions(use_imu=False))
    with pytest.raises(RuntimeError, match="fell over"):
        for gray, t in frames:
            vo.add(gray, t)
        vo.finish()
    vo.close()
    assert not [t for t in threading.enumerate() if t.name.startswith("playful-ba")]


def drift_scene() -> np.ndarray:
    """150 points 1.5-12 m away (uniform in inverse depth: their parallax differs, so that no
    homography explains a translation)."""
    rng = np.random.default_rng(0)
    Z = 1 / rng.uniform(1 / 12, 1 / 1.5, 150)
    return np.column_stack([rng.uniform(-0.6, 0.6, 150) * Z, rng.uniform(-0.4, 0.4, 150) * Z, Z])


DRIFT = np.array([0.6, 0.0, 0.8])  # sideways and forwards: no rotation explains that image motion


def slow_drift(vo, X: np.ndarray, speed: float, seconds: float) -> None:
    """Frames 0.1 s apart from a camera drifting along ``DRIFT`` at ``speed`` m/s past the points
    ``X``, without turning (exact projections: all the image motion is parallax)."""
    for i in range(int(round(seconds / 0.1)) + 1):
        Y = X - DRIFT * speed * 0.1 * i
        fr = odometry._Frame(0.1 * i, np.arange(len(X)), Y[:, :2] / Y[:, 2:3], None, segment=vo.segment, index=i)
        vo.frames.append(fr)
        vo._step(fr)


def test_a_map_starts_on_a_slow_drift_before_the_initialisation_times_out():
    """Without IMU, the parallax a map needs eases off after INIT_EASE_S of waiting: a camera drifting
    so slowly that its median parallax reaches 75 % of INIT_PX_NO_IMU only at the timeout still starts
    a map, and moves the way it drifts. (Without the easing, no map: 7 of the 31 frames posed, by
    rotations; each restart threw the baseline away, as on karma.mp4 at 10 frames a second.)"""
    from playful.ingest.calibration import approximate_camera

    cam = approximate_camera(320, 240)
    need = odometry.INIT_PX_NO_IMU * cam.focal / odometry.REFERENCE_FOCAL
    X = drift_scene()
    moved = X - DRIFT * 0.01  # 1 cm on: the image motion (px) grows about linearly over a few cm
    per_m = cam.focal * np.median(np.linalg.norm(moved[:, :2] / moved[:, 2:] - X[:, :2] / X[:, 2:], axis=1)) / 0.01
    speed = 0.75 * need / (per_m * odometry.INIT_TIMEOUT_S)
    vo = VisualOdometry(cam, VOOptions(mask=None, use_imu=False))
    slow_drift(vo, X, speed, odometry.INIT_TIMEOUT_S)
    assert vo.maps == 1 and vo.kf is not None
    assert odometry.INIT_EASE_S < vo.kf.time <= odometry.INIT_TIMEOUT_S
    first, second = vo.map_first[1], vo.kf
    step = second.C - first.C
    assert np.degrees(np.arccos(min(1.0, step @ DRIFT / np.linalg.norm(step)))) < 2.0, step  # the way it drifted
    assert all(f.valid for f in vo.frames)
    vo.close()


def test_edge_normals_turn_with_the_lens_into_normalised_coordinates():
    """A straight 3D edge is a curve in a fisheye image but a straight line in normalised
    coordinates: the normal the tracker measures in pixels must come out across that line."""
    from playful.ingest.calibration import Camera

    K = np.array([[160.0, 0, 160], [0, 160.0, 120], [0, 0, 1]])
    cam = Camera(320, 240, K, np.array([0.05, -0.02, 0.004, -0.001]), "fisheye", "test")
    vo = VisualOdometry(cam, VOOptions(use_imu=False))
    a, d = np.array([-1.2, -0.6, 1.0]), np.array([1.0, 0.3, 0.4])  # the edge: a + s d, camera frame
    s = np.linspace(0.2, 2.2, 7)
    line = a + s[:, None] * d
    pts = cam.project(line[:, :2] / line[:, 2:])
    ahead, behind = a + (s + 1e-4)[:, None] * d, a + (s - 1e-4)[:, None] * d
    tangent_px = cam.project(ahead[:, :2] / ahead[:, 2:]) - cam.project(behind[:, :2] / behind[:, 2:])
    tangent_px /= np.linalg.norm(tangent_px, axis=1, keepdims=True)
    normal_px = np.stack([tangent_px[:, 1], -tangent_px[:, 0]], 1)
    xn = cam.normalise(pts)
    normals = vo._normalised_normals(pts, xn, normal_px)
    along = ahead[:, :2] / ahead[:, 2:] - behind[:, :2] / behind[:, 2:]  # the line in normalised coordinates
    along /= np.linalg.norm(along, axis=1, keepdims=True)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)
    assert np.abs(np.sum(normals * along, axis=1)).max() < 2e-3  # across the line, to 0.1 deg
    assert np.abs(np.sum(normal_px * along, axis=1)).max() > 0.05  # the pixel normal itself is not
    corners = vo._normalised_normals(pts, xn, np.zeros_like(pts))
    assert not corners.any()


def test_the_essential_matrix_rotation_replaces_a_pnp_rotation_only_near_it():
    """Without IMU a PnP rotation is replaced by the rotation of the essential matrix to the last
    keyframe, of E's two rotations the one near PnP's, where they agree within E_AGREE_DEG."""
    from playful.geometry import matrix_to_rotvec, rotvec_to_matrix
    from playful.ingest.calibration import approximate_camera
    from playful.ingest.vo.solvers import project

    rng = np.random.default_rng(3)
    cam = approximate_camera(320, 240)
    vo = VisualOdometry(cam, VOOptions(use_imu=False))
    X = rng.uniform([-2, -1.5, 3], [2, 1.5, 6], (80, 3))
    R1, C1 = np.eye(3), np.zeros(3)
    R2, C2 = rotvec_to_matrix(np.radians([1.0, 4.0, 0.5])), np.array([0.25, 0.02, 0.05])
    ids = np.arange(80)
    vo.kf = odometry._Frame(0.0, ids, project(R1, C1, X)[0], None, R=R1, C=C1, valid=True)
    fr = odometry._Frame(0.1, ids, project(R2, C2, X)[0], None)

    def angle(A, B):
        return float(np.degrees(np.linalg.norm(matrix_to_rotvec(A.T @ B))))

    inl = np.ones(80, bool)
    for off_deg, replaced in ((1.0, True), (2.5, True), (4.0, False)):
        R_pnp = R2 @ rotvec_to_matrix(np.radians([0.0, off_deg, 0.0]))
        R, C, _ = vo._refine_rotation(fr, R_pnp, C2 + 0.01, inl, X, fr.xn)
        if replaced:
            assert angle(R, R2) < 0.01 and np.linalg.norm(C - C2) < 1e-3, off_deg
        else:
            np.testing.assert_array_equal(R, R_pnp)


def test_the_local_bundle_adjustment_brings_the_latest_poses_back_and_leaves_the_frozen_ones():
    """Without IMU, tracking goes on from the map's latest frames as a bundle adjustment leaves them:
    the poses of the latest valid frames not frozen (at most LOCAL_BA_FRAMES, the first LOCAL_BA_HELD
    held) come back from an error, and the landmarks they see move with them; the held and the frozen
    frames stay to the bit; an anchor (which holds its keyframe's pose arrays) sees the adjusted pose."""
    from playful.ingest.calibration import approximate_camera
    from tests.ingest.vo.test_refine import scene, step_rotation_errors

    frames, R, C, X = scene(jumps=0.0, seed=3, n=30)
    rng = np.random.default_rng(7)
    for i, f in enumerate(frames):
        f.index = i
        if i >= 19:  # tracking went off after the held frames (14-18): about 0.4 deg and 2 cm
            f.R = R[i] @ rotvec_to_matrix(rng.normal(0, 0.004, (1, 3)))[0]
            f.C = C[i] + rng.normal(0, 0.02, 3)
        else:
            f.R, f.C = R[i].copy(), C[i].copy()
    cam = approximate_camera(320, 240)
    vo = VisualOdometry(cam, VOOptions(use_imu=False))
    vo.frames.extend(frames)
    vo.maps, vo.map_first[1] = 1, frames[0]
    for j in range(len(X)):
        vo._landmark(j, X[j] + rng.normal(0, 0.03, 3))
    vo._frozen_to = 14  # inside the latest LOCAL_BA_FRAMES: frames 10-13 must not take part
    t = int(frames[-1].ids[0])
    vo.anchors[t] = odometry._Anchor(frames[-1].xn[0], frames[-1].R, frames[-1].C)
    before = [(f.R.copy(), f.C.copy()) for f in frames]
    start = {j: x.copy() for j, x in vo.landmarks.items()}

    vo._local_adjust(frames[-1])
    window = frames[vo._frozen_to:][-odometry.LOCAL_BA_FRAMES:]
    held = odometry.LOCAL_BA_HELD
    assert window[0].index == 14 and len(window) == 16
    for f, (R0, C0) in zip(frames, before):
        if f.index < window[held].index:  # frozen, or held (frames 15-18 would move if 10-13 took part)
            np.testing.assert_array_equal(f.R, R0)
            np.testing.assert_array_equal(f.C, C0)
    free = window[held - 1:]
    errors = step_rotation_errors(free, R[free[0].index:])
    drifted = step_rotation_errors([dataclasses.replace(f, R=R0) for f, (R0, _) in zip(frames, before)][free[0].index:],
                                   R[free[0].index:])
    # measured (scene seeds 3-6): medians 0.09-0.15 deg against 0.48, largest 0.23-0.30 against 0.62
    assert np.median(errors) < 0.4 * np.median(drifted) and errors.max() < 0.5 * drifted.max()
    adjusted = [j for j in range(len(X)) if not np.array_equal(vo.landmarks[j], start[j])]
    assert len(adjusted) > 60  # 77-91: the points the window sees three times, for tracking and the refinement alike
    assert all(np.array_equal(vo.points[(1, j)], vo.landmarks[j]) for j in range(len(X)))
    assert vo.anchors[t].R is frames[-1].R and not np.array_equal(frames[-1].R, before[-1][0])
    vo.close()


def test_a_failure_leaves_the_waiting_frames_of_an_initialisation_as_a_timeout_would():
    """A camera turning on the spot loses its map (no baseline for new landmarks), waits for a new one,
    then loses its tracks (a white wall): frames a rotation placed keep their zero steps, a waiting
    frame whose motion a rotation explained becomes one, the others stay invalid."""
    from playful.geometry import rotvec_to_matrix as turn
    from playful.ingest.calibration import approximate_camera

    vo = VisualOdometry(approximate_camera(320, 240), VOOptions(use_imu=False))
    ids, xn = np.arange(40), np.zeros((40, 2))
    first = odometry._Frame(0.0, ids, xn, None, R=turn(np.array([0.0, 0.2, 0.0])), C=np.array([1.0, 2.0, 3.0]),
                            valid=True, index=0)
    placed = odometry._Frame(0.1, ids, xn, None, R=first.R @ turn(np.array([0.0, 0.01, 0.0])),
                             C=first.C.copy(), valid=True, index=1)
    explained = odometry._Frame(0.2, ids, xn, None, R_rel=turn(np.array([0.0, 0.03, 0.0])), index=2)
    unexplained = odometry._Frame(0.3, ids, xn, None, index=3)
    wall = odometry._Frame(0.4, np.zeros(0, np.int64), np.zeros((0, 2)), None, index=4)
    vo.frames += [first, placed, explained, unexplained, wall]
    vo.init_frame, vo.pending = first, [placed, explained, unexplained]
    vo._step(wall)
    assert vo.failures == [(0.4, "0 tracks")] and vo.segment == 1 and vo.init_frame is None
    assert placed.valid and np.array_equal(placed.C, first.C)
    assert explained.valid and np.array_equal(explained.C, first.C)
    np.testing.assert_allclose(explained.R, first.R @ explained.R_rel.T)
    assert not unexplained.valid and not wall.valid
    vo.close()


def test_with_imu_the_compiled_kernels_are_never_loaded(long_walk, monkeypatch):
    """With IMU rotations nothing needs numba's kernels (no bundle adjustment; the centre solver runs
    in numpy), so a GoPro ingest never pays numba's import; without IMU they are loaded once."""
    from playful.ingest.vo import compiled

    monkeypatch.setattr(compiled, "_MODULE", compiled._UNSET)
    vo = run(long_walk, imu=True)
    vo.finish()
    assert compiled._MODULE is compiled._UNSET and vo.compiled_solvers is False
    vo = run(long_walk, imu=False)
    vo.finish()
    assert compiled._MODULE is not compiled._UNSET and vo.compiled_solvers is (compiled._MODULE is not None)
