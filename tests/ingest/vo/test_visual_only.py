"""VO from the images alone: accuracy on small synthetic recordings, the RANSAC draws, the refinement on
its thread (the same poses, to the bit; one BLAS thread; errors and closing), and a map on a slow drift.

Accuracy bounds are the benchmark's targets (median <= 5 deg, p90 <= 10, < 5 % invalid, scale
<= 0.2) on a small recording (320x240, 6 s, 13 moving steps, so that the tests stay fast): its p90
is the second-worst step, so the seed test below also holds the bounds for other RANSAC draws.
"""

from __future__ import annotations

import shutil
import threading

import av
import numpy as np
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

from playful.geometry import matrix_to_rotvec
from playful.ingest.calibration import approximate_camera, load_calibration
from playful.ingest.frame_telemetry import recording_telemetry
from playful.ingest.poses import poses_at
from playful.ingest.trajectories import read_trajectory
from playful.ingest.vo import VisualOnlyOdometry, VOOptions, VOTuning, compiled, refine
from playful.ingest.vo.frames import Observation
from playful.ingest.vo.metrics import pose_metrics
from tests.ingest.vo.helpers import ingest_vo, metrics_of, run


def angle_deg(R):
    return np.degrees(np.linalg.norm(matrix_to_rotvec(R), axis=-1))


def test_vo_without_imu_follows_the_true_motion(walk, tmp_path):
    row, frames = ingest_vo(walk, tmp_path, vo_imu=False)
    assert row.pose_source == "vo"
    m = metrics_of(walk, frames)
    assert m["steps_moving"] >= 10
    assert m["dir_median"] <= 5.0 and m["dir_p90"] <= 10.0, m
    assert m["invalid"] < 0.05 and m["scale_median"] <= 0.2, m


@pytest.mark.slow
def test_another_seed_draws_another_estimate_and_the_same_seed_the_same(walk):
    """``VOOptions.seed`` (what benchmarks/vo_noise.py varies) reaches every RANSAC draw, the VO's own
    and OpenCV's: the same seed gives the same poses, another one other poses, as accurate. (Their
    coordinates need not be comparable: another draw may start a new map.)"""
    cam = load_calibration(walk.with_suffix(".intrinsics.json"))
    with av.open(str(walk)) as container:
        frames = [(f.to_ndarray(format="gray"), float(f.time)) for f in container.decode(video=0)]
    truth = read_trajectory(walk.with_suffix(".tum"), "tum")
    tracks, figures = [], []
    for seed in (0, 0, 1, 2):
        vo = VisualOnlyOdometry(cam, VOOptions(use_imu=False, seed=seed))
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


@pytest.mark.slow
def test_real_stabilised_video_turns_with_cori_times_iori(gopro_dir, tmp_path):
    """max-heromode.mp4 is stabilised: vision-only rotation deltas follow the image, CORI x IORI, not CORI."""
    from playful.geometry import quat_slerp, quat_to_matrix, rotvec_to_matrix
    from playful.ingest.frame_telemetry import sample
    from playful.ingest.imu_rotation import image_orientation

    video = tmp_path / "max-heromode.mp4"
    shutil.copy(gopro_dir / "max-heromode.mp4", video)
    row, frames = ingest_vo(video, tmp_path / "cat", vo_imu=False)
    assert row.pose_source == "vo" and sum(frames["pose_valid"]) >= 0.9 * row.frames_kept
    times = np.array(frames["time"])
    joined = recording_telemetry([video], [0.0])
    ok = np.array(frames["action_valid"], bool)[:-1]
    vo = rotvec_to_matrix(np.array([r for r, v in zip(frames["rot_delta"][:-1], ok) if v]))
    errors = {}
    for name, stream in (("CORI", joined.orientation), ("image", image_orientation([video], [0.0], joined))):
        R = quat_to_matrix(sample(stream, times, quat_slerp, width=4))
        delta = np.einsum("nji,njk->nik", R[:-1], R[1:])[ok]
        errors[name] = np.median(angle_deg(np.einsum("nji,njk->nik", vo, delta)))
    assert errors["image"] < 0.3 and errors["CORI"] > 1.0, errors


@pytest.mark.slow
def test_the_refinement_thread_gives_the_poses_it_gives_inline(long_walk):
    """Windows are adjusted on a worker thread while tracking goes on (and adjusts its latest frames
    itself): the poses are those of adjusting each window as it is taken, to the bit, whatever the
    thread's timing (two threaded runs, one inline)."""
    tracks, local = [], []
    for threaded in (True, False, True):
        vo = run(long_walk, imu=False, threaded=threaded)
        tracks.append(vo.finish())
        local.append(vo.local_adjustments)
    assert min(local) > 10 and len(set(local)) == 1  # every local_ba_every localised frames where a map has enough
    for track in tracks[1:]:
        np.testing.assert_array_equal(tracks[0].T_wc, track.T_wc)
        np.testing.assert_array_equal(tracks[0].valid, track.valid)


def blas_threads() -> set[int]:
    return {d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"}


@pytest.mark.slow
def test_blas_has_one_thread_from_start_to_finish(long_walk, monkeypatch):
    """The refinement's thread and tracking adjust at once, so the BLAS thread count must stay put
    while a VO runs (OpenBLAS sums otherwise at another count): one thread from the VO's start to
    its finish, in the refinement's thread too (threadpoolctl lets only the thread that set a
    limit change it), and the threads given back after. With IMU BLAS is left as it is."""
    seen, inner = [], refine.adjust_window

    def adjust(*args, **kwargs):
        seen.append((threading.current_thread().name, blas_threads()))
        return inner(*args, **kwargs)

    monkeypatch.setattr(refine, "adjust_window", adjust)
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


@pytest.mark.slow
def test_a_track_given_up_before_its_end_leaves_no_thread(long_walk):
    """A recording that fails mid-decode closes its VO without finishing it: the refinement's worker,
    which has taken windows by then, ends with it."""
    cam, frames, _ = long_walk
    vo = VisualOnlyOdometry(cam)
    for gray, t in frames[:150]:
        vo.add(gray, t)
    assert vo.refinement.released >= 45  # windows were taken, so the worker ran
    vo.close()
    assert not [t for t in threading.enumerate() if t.name.startswith("playful-ba")]


@pytest.mark.slow
def test_a_window_that_fails_on_the_worker_raises_in_the_tracking_thread(long_walk, monkeypatch):
    """...at the next frame or at the end, and closing the VO afterwards raises nothing."""
    inner = refine.adjust_window

    def broken(*args, **kwargs):
        if threading.current_thread().name.startswith("playful-ba"):
            raise RuntimeError("bundle adjustment fell over")
        return inner(*args, **kwargs)  # tracking's own local adjustment works

    monkeypatch.setattr(refine, "adjust_window", broken)
    cam, frames, _ = long_walk
    vo = VisualOnlyOdometry(cam)
    with pytest.raises(RuntimeError, match="fell over"):
        for gray, t in frames:
            vo.add(gray, t)
        vo.finish()
    vo.close()
    assert not [t for t in threading.enumerate() if t.name.startswith("playful-ba")]


DRIFT = np.array([0.6, 0.0, 0.8])  # sideways and forwards: no rotation explains that image motion


def drift_scene() -> np.ndarray:
    """150 points 1.5-12 m away (uniform in inverse depth: their parallax differs, so that no
    homography explains a translation)."""
    rng = np.random.default_rng(0)
    Z = 1 / rng.uniform(1 / 12, 1 / 1.5, 150)
    return np.column_stack([rng.uniform(-0.6, 0.6, 150) * Z, rng.uniform(-0.4, 0.4, 150) * Z, Z])


def test_a_map_starts_on_a_slow_drift_before_the_initialisation_times_out():
    """The parallax a map needs eases off after ``init_ease_s`` of waiting: a camera drifting so slowly
    that its median parallax reaches 75 % of ``init_px_no_imu`` only at the timeout still starts a map,
    and moves the way it drifts. (Without the easing each restart would throw the baseline away, and
    only rotations would pose frames.)"""
    tuning = VOTuning()
    cam = approximate_camera(320, 240)
    need = tuning.init_px_no_imu * cam.focal / tuning.reference_focal
    X = drift_scene()
    moved = X - DRIFT * 0.01  # 1 cm on: the image motion (px) grows about linearly over a few cm
    per_m = cam.focal * np.median(np.linalg.norm(moved[:, :2] / moved[:, 2:] - X[:, :2] / X[:, 2:], axis=1)) / 0.01
    speed = 0.75 * need / (per_m * tuning.init_timeout_s)
    vo = VisualOnlyOdometry(cam, VOOptions(mask=None, use_imu=False))
    for i in range(int(round(tuning.init_timeout_s / 0.1)) + 1):  # frames 0.1 s apart, exact projections
        Y = X - DRIFT * speed * 0.1 * i
        vo.add_observation(Observation(0.1 * i, np.arange(len(X)), Y[:, :2] / Y[:, 2:3], None, None))
    assert vo.maps == 1 and vo.map.keyframe is not None
    assert tuning.init_ease_s < vo.map.keyframe.time <= tuning.init_timeout_s
    first, second = vo.map_first[1], vo.map.keyframe
    step = second.C - first.C
    assert np.degrees(np.arccos(min(1.0, step @ DRIFT / np.linalg.norm(step)))) < 2.0, step  # the way it drifted
    assert all(f.valid for f in vo.frames)
    vo.close()


@pytest.mark.slow
def test_the_compiled_kernels_are_decided_once(long_walk):
    """Whether the solvers run in numba's kernels is decided for the whole recording, as the process can."""
    vo = run(long_walk, imu=False)
    vo.finish()
    assert vo.compiled_solvers is (compiled.kernels() is not None)
