"""Visual odometry accuracy and cost on synthetic recordings with ground truth, and on a real GoPro file.

    python benchmarks/vo.py                     # play + push at 640x480, 3 recordings of 20 s each
    python benchmarks/vo.py --recordings 1 --seconds 10   # quicker
    python benchmarks/vo.py --videos /tmp/vo/bench   # reuse recordings made before (play/ and push/ inside)
    python benchmarks/vo.py --seeds 1 2 3 4 5 6 7    # 7 synthetic sets: figures per set and over all of them

No-IMU VO is sensitive to its input: a change as small as ``VOTuning.ransac_px``
1.49 instead of 1.5 can turn one set's pooled play p90 from single digits to tens
of degrees (one recording's map goes wrong), and another set of recordings gives
another p90. Judge a change on several seeds (``--seeds``, pooled over all sets at
the end), not on one set's p90, and against the spread of the VO's own RANSAC draws
(``benchmarks/vo_noise.py``).

For every recording it runs ``play ingest`` three times (fps 5, size 256, one
worker): ``--poses none`` (the baseline ingest time), ``--poses vo`` with IMU
rotations and ``--poses vo`` without (``vo_imu=False``), and prints per
recording and pooled over each kind (steps of all recordings together):

* direction error (deg) of actions, median and p90, counting only steps where the
  true camera moves more than 1 cm between kept frames (5 cm/s);
* scale consistency: one scale per recording, median |s |a_vo| / |a_true| - 1|;
* ATE (m, after Sim(3) Umeyama alignment), RPE (translation m per step after the
  scale fit; rotation deg per step), and the fraction of kept frames invalid;
* ingest time with VO against without (target: at most 1.5x), wall and CPU (VO runs on a
  thread of its own, so wall time gains where a core is free; CPU time does not), here and on
  ``--speed-files`` (default: benchmarks/ingest.py's cached 1080p30 H.264 video). On the real
  files each ingest is timed twice and the faster run kept (one run's wall time moves by a tenth
  here), the baseline's too.

Last, VO's memory as a recording goes on: what it holds per tracked frame (the poses; tracks
only while a frame may still change or wait for the refinement's window) against one frame's
tracks, which keeping them all would add.

Without IMU the bundle adjustments and the known-rotation centre's RANSAC run in numba's
kernels (``vo.kernels``); on the real files the no-IMU ingest is also timed with them in
numpy (as where numba cannot be used), the kernels' baseline in the same run. numba's
import and the kernels' load (about 0.6 s, once per process) are paid before anything is
timed; the script's first line says how long they took.

The real files are 10 s clips: their last refinement windows run after decoding, on one
core. ``max-heromode.mp4``'s video 4 times over (remuxed, no telemetry) shows the ratio a
longer recording has.

Targets (issue 4): median <= 3 deg with IMU, <= 5 without; p90 <= 10; < 5 % invalid;
scale median <= 0.2. Then, on the real files ``tests/fixtures/gopro/max-heromode.mp4``
and ``karma.mp4`` (no translation truth), VO rotation deltas without IMU against
the IMU rotation VO uses with it (CORI x IORI on the stabilised MAX file, GYRO on
the HERO5), and against CORI alone where there is one.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import av
import numpy as np
import pyarrow.parquet as pq

# the checkout this script is in, before an installed playful (as in vo_noise.py): run from another
# worktree, it would otherwise measure whichever checkout the editable install points at
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from playful.geometry import matrix_to_rotvec, pose_from_tq, quat_to_matrix  # noqa: E402
from playful.ingest import IngestConfig, ingest  # noqa: E402
from playful.ingest import catalog as cat  # noqa: E402
from playful.ingest.calibration import approximate_camera  # noqa: E402
from playful.ingest.poses import poses_at  # noqa: E402
from playful.ingest.trajectories import read_trajectory  # noqa: E402
from playful.ingest.vo.metrics import pose_metrics  # noqa: E402

FIXTURES = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "gopro"
REAL_FILES = {"max-heromode.mp4": "GoPro MAX in HERO mode, 848x480 H.264 29.97 fps, stabilised, CORI and IORI",
              "karma.mp4": "HERO5 Black on the Karma drone, 854x480 H.264 29.97 fps, GYRO only"}


def make_videos(root: Path, recordings: int, seconds: float, seed: int, fps: float = 10.0) -> None:
    from playful.synth import SynthConfig, synth

    for kind in ("play", "push"):
        if not (root / kind).is_dir():
            synth(SynthConfig(out=root / kind, kind=kind, recordings=recordings, seconds=seconds, fps=fps,
                              size=(640, 480), workers=1, seed=seed))


def run_ingest(video: Path, out: Path, **options) -> tuple[cat.RecordingRow, dict, float, float]:
    """(row, frames, wall s, CPU s of all threads) of one single-worker ingest."""
    shutil.rmtree(out, ignore_errors=True)
    t0, c0 = time.perf_counter(), time.process_time()
    summary = ingest(IngestConfig(videos=video, out=out, fps=5, size=256, workers=1, decode_threads=1, **options))
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    (row,) = summary.rows
    if not row.ok:
        raise SystemExit(f"{video}: {row.error}")
    return row, pq.read_table(cat.frames_path(out, row.id)).to_pydict(), elapsed, cpu


def fastest(runs: list[tuple]) -> tuple:
    """The run of ``run_ingest``'s with the least wall time (its CPU time with it)."""
    return min(runs, key=lambda r: r[2])


def frame_poses(frames: dict) -> tuple[np.ndarray, np.ndarray]:
    T = np.tile(np.eye(4), (len(frames["time"]), 1, 1))
    for i, p in enumerate(frames["pose"]):
        if p is not None:
            T[i] = pose_from_tq(np.array(p[:3]), np.array(p[3:]))
    return T, np.array(frames["pose_valid"], bool)


def segment_of(frames: dict) -> np.ndarray:
    """Each kept frame's VO segment (-1 where invalid): steps between two are not actions."""
    return np.array([-1 if s is None else s for s in frames["pose_segment"]])


def set_folder(root: Path, seed: int, seeds: list[int]) -> Path:
    """Where one synthetic set lives under ``--videos``: the folder itself, or seed<N>/ among several."""
    return root / f"seed{seed}" if len(seeds) > 1 else root


def evaluate(video: Path, frames: dict) -> dict:
    T, valid = frame_poses(frames)
    truth = poses_at(read_trajectory(video.with_suffix(".tum"), "tum"), times=np.array(frames["time"]),
                     source_indices=np.array(frames["source_index"]))
    return pose_metrics(T, valid, truth.T_wc, truth.valid, moving=0.01, segment=segment_of(frames))


def fmt(m: dict) -> str:
    return (f"dir med {m['dir_median']:5.2f} p90 {m['dir_p90']:6.2f} deg | scale {m['scale_median']:.3f} | "
            f"ATE {m['ate']:.3f} m (path {m.get('path_length', float('nan')):.1f} m) | "
            f"RPE {m['rpe_t'] * 100:.1f} cm {m['rpe_r']:.2f} deg | invalid {100 * m['invalid']:.1f} % | "
            f"{m['steps_moving']} moving steps")


def pool(ms: list[dict]) -> tuple[np.ndarray, np.ndarray, float]:
    """Direction errors and scale errors of all moving steps of the recordings ``ms``, and their invalid share."""
    d = np.concatenate([np.zeros(0)] + [m["dir_errors"] for m in ms if "dir_errors" in m])
    s = np.concatenate([np.zeros(0)] + [m["scale_errors"] for m in ms if "scale_errors" in m])
    return d, s, sum(m["invalid"] * m["frames"] for m in ms) / sum(m["frames"] for m in ms)


def pct(a: np.ndarray, q: float) -> float:
    """The q-th percentile of ``a``; NaN when it is empty (no step moved)."""
    return float(np.percentile(a, q)) if len(a) else float("nan")


def pooled(ms: list[dict]) -> str:
    d, s, invalid = pool(ms)
    return (f"dir med {pct(d, 50):5.2f} p90 {pct(d, 90):6.2f} deg | scale {pct(s, 50):.3f} | "
            f"invalid {100 * invalid:.1f} % | {len(d)} moving steps | ATE mean {np.mean([m['ate'] for m in ms]):.3f} m")


def _deltas(R: np.ndarray) -> np.ndarray:
    return np.array([matrix_to_rotvec(R[i].T @ R[i + 1]) for i in range(len(R) - 1)])


def folder_with(video: Path, folder: Path) -> Path:
    """A fresh folder holding a copy of one video (ingest takes folders; the fixtures are read-only)."""
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    shutil.copy(video, folder / video.name)
    return folder


@contextmanager
def cpu_by_thread():
    """CPU seconds of each of the ingest's threads while inside: the decoder (this thread), the VO's
    tracking and state machine (``VOFeeder``) and the refinement's windows."""
    from playful.ingest.vo_feeder import VOFeeder
    from playful.ingest.vo.refine import Refinement

    cpu = {"decoder": 0.0, "tracking": 0.0, "state machine": 0.0, "refinement": 0.0}
    patched = [(VOFeeder, "_track", "tracking"), (VOFeeder, "_pose", "state machine"),
               (Refinement, "_adjust", "refinement")]
    originals = [getattr(owner, name) for owner, name, _ in patched]

    def timed(method, key):
        def run(*args):
            start = time.thread_time()
            try:
                return method(*args)
            finally:
                cpu[key] += time.thread_time() - start
        return run

    for (owner, name, key), method in zip(patched, originals):
        setattr(owner, name, timed(method, key))
    start = time.thread_time()
    try:
        yield cpu
    finally:
        cpu["decoder"] = time.thread_time() - start
        for (owner, name, _), method in zip(patched, originals):
            setattr(owner, name, method)


@contextmanager
def numpy_kernels():
    """Inside, the VO's inner loops run in numpy, as where numba cannot be used; yields whether the
    compiled kernels are what runs outside (else there is nothing to compare)."""
    from playful.ingest.vo import compiled

    kernels = compiled.kernels()
    compiled._MODULE = None
    try:
        yield kernels is not None
    finally:
        compiled._MODULE = kernels


def load_kernels() -> None:
    """Which inner loops run, loaded before anything is timed (numba's import and the cached kernels'
    load happen once per process: the first vision-only ingest of a ``play ingest`` pays them)."""
    from playful.ingest.vo import compiled

    t0 = time.perf_counter()
    kernels = compiled.kernels()
    took = time.perf_counter() - t0
    print(f"VO inner loops: {'numba kernels' if kernels else 'numpy (numba cannot be used)'}, "
          f"loaded in {took:.2f} s (once per process; the first run after an install also compiles them)\n")


def real_file(tmp: Path, path: Path, about: str) -> None:
    """A real GoPro file (no translation truth): VO rotation deltas without IMU against the IMU
    rotation VO uses with it (CORI x IORI on stabilised video, else CORI, else integrated GYRO),
    and against CORI alone where there is one; ingest time with and without VO."""
    from playful.geometry import quat_slerp, rotvec_to_matrix
    from playful.ingest.frame_telemetry import recording_telemetry, sample

    if not path.is_file():
        print(f"\n{path} not found; real-file check skipped")
        return
    videos = folder_with(path, tmp / "real")
    print(f"\nreal file {path.name} ({about}; no --calib: the GoPro Wide approximation)")
    nones = [run_ingest(videos, tmp / "real_none", poses="none")[2:] for _ in range(2)]  # the first warms up
    t_none, c_none = min(t for t, _ in nones), min(c for _, c in nones)
    # each timed as often as the baseline, its fastest run kept: one run's wall time moves by a tenth
    # on these machines, and the ratio's error with it
    with cpu_by_thread() as cpu:
        runs = {False: run_ingest(videos, tmp / "real_False", poses="vo", vo_imu=False)}
    wall_by_thread = runs[False][2]  # of the run the CPU by thread is of
    runs[False] = fastest([runs[False], run_ingest(videos, tmp / "real_False", poses="vo", vo_imu=False)])
    runs[True] = fastest([run_ingest(videos, tmp / "real_True", poses="vo", vo_imu=True) for _ in range(2)])
    with numpy_kernels() as kernels:
        numpy_run = fastest([run_ingest(videos, tmp / "real_numpy", poses="vo", vo_imu=False)
                             for _ in range(2)]) if kernels else None
    with_imu = runs[True][1]
    rows = lambda fr: np.array([r if r is not None else [np.nan] * 3 for r in fr["rot_delta"][:-1]])  # noqa: E731
    refs = {f"IMU rotation ({runs[True][0]['pose_source']})": rows(with_imu)}
    joined = recording_telemetry([videos / path.name], [0.0])
    if joined is not None and joined.orientation is not None:
        cori = quat_to_matrix(sample(joined.orientation, np.array(with_imu["time"]), quat_slerp, width=4))
        refs["CORI alone"] = _deltas(cori)
    for imu, (_, fr, el, cpu_s) in runs.items():
        ok = np.array(fr["action_valid"], bool)[:-1]
        print(f"  VO {'with' if imu else 'without'} IMU: {ok.sum()} valid steps of {len(ok)}, pose_valid "
              f"{100 * np.mean(fr['pose_valid']):.0f} %, ingest {el:.2f} s vs {t_none:.2f} s without VO "
              f"= {el / t_none:.2f}x (CPU {cpu_s / c_none:.2f}x)")
    if numpy_run is not None:  # the baseline of the compiled kernels, in the same run
        print(f"  VO without IMU, its inner loops in numpy (no numba): ingest {numpy_run[2]:.2f} s = "
              f"{numpy_run[2] / t_none:.2f}x (CPU {numpy_run[3] / c_none:.2f}x)")
    print("  CPU by thread, ingest without IMU: " + ", ".join(f"{k} {v:.2f} s" for k, v in cpu.items())
          + f" (wall {wall_by_thread:.2f} s: where the sum nears twice the wall, two cores are full)")
    vo_d = rows(runs[False][1])
    for name, ref in refs.items():
        ok = np.isfinite(vo_d).all(1) & np.isfinite(ref).all(1)
        if not ok.any():
            continue
        err = np.array([np.degrees(np.linalg.norm(matrix_to_rotvec(rotvec_to_matrix(v).T @ rotvec_to_matrix(r))))
                        for v, r in zip(vo_d[ok], ref[ok])])
        mag = np.degrees(np.linalg.norm(ref[ok], axis=1))
        print(f"    VO without IMU vs {name:26s}: its deltas median {np.median(mag):.2f} deg (p90 "
              f"{np.percentile(mag, 90):.2f}); |VO - it| median {np.median(err):.2f} deg, p90 "
              f"{np.percentile(err, 90):.2f}, max {err.max():.2f} over {ok.sum()} steps")
    a0, a1 = (np.array([r if r is not None else [np.nan] * 3 for r in runs[i][1]["action"]]) for i in (False, True))
    both = np.isfinite(a0).all(1) & np.isfinite(a1).all(1) & (np.linalg.norm(a0, axis=1) > 0.05) \
        & (np.linalg.norm(a1, axis=1) > 0.05)
    if both.any():
        c = np.sum(a0[both] * a1[both], 1) / np.linalg.norm(a0[both], axis=1) / np.linalg.norm(a1[both], axis=1)
        ang = np.degrees(np.arccos(np.clip(c, -1, 1)))
        print(f"  translation direction, VO with IMU vs without (no truth; agreement only): "
              f"median {np.median(ang):.1f} deg, p90 {np.percentile(ang, 90):.1f} over {both.sum()} steps "
              f"with both norms > 0.05")


def looped(path: Path, times: int, out: Path) -> Path:
    """``path``'s video stream remuxed ``times`` times in a row (timestamps shifted): a longer
    recording, for the ingest ratio without the fixed tail a 10 s clip pays. The remux has no gpmd
    track, so it gets the clip's lens as an intrinsics sidecar (the GoPro Wide approximation)."""
    with av.open(str(path)) as src:
        stream = src.streams.video[0]
        packets = [p for p in src.demux(stream) if p.dts is not None]
        step = packets[1].pts - packets[0].pts if len(packets) > 1 else 1
        span = max(p.pts for p in packets) - min(p.pts for p in packets) + step
        out.parent.mkdir(parents=True, exist_ok=True)
        with av.open(str(out), "w") as dst:
            copy = dst.add_stream_from_template(stream)
            for i in range(times):
                for p in packets:
                    q = av.Packet(bytes(p))
                    q.pts, q.dts, q.duration = p.pts + i * span, p.dts + i * span, p.duration
                    q.time_base, q.is_keyframe, q.stream = stream.time_base, p.is_keyframe, copy
                    dst.mux(q)
        cam = approximate_camera(stream.width, stream.height, gopro=True)
    out.with_name(out.stem + ".intrinsics.json").write_text(json.dumps(
        {"width": cam.width, "height": cam.height, "model": cam.model, "camera_matrix": cam.K.tolist(),
         "dist_coeffs": cam.dist.tolist()}))
    return out


def long_recording(tmp: Path, path: Path, times: int = 4) -> None:
    """The no-IMU ingest ratio of ``path`` ``times`` times over: in a 10 s clip the last refinement
    windows (a segment's last waits for its end) run after decoding on one core; a longer recording
    adjusts them while it decodes, and pays that tail once."""
    if not path.is_file():
        return
    video = looped(path, times, tmp / "long" / path.stem / f"{path.stem}-x{times}.mp4")
    nones = [run_ingest(video.parent, tmp / "long_none", poses="none")[2:] for _ in range(2)]
    t_none, c_none = min(t for t, _ in nones), min(c for _, c in nones)
    row, _, el, cpu_s = fastest([run_ingest(video.parent, tmp / "long_vo", poses="vo", vo_imu=False)
                                 for _ in range(2)])
    print(f"  {path.name} {times} times over ({row.poses_valid} of {row.frames_kept} kept frames posed), "
          f"VO without IMU: ingest {el:.2f} s vs {t_none:.2f} s = {el / t_none:.2f}x (CPU {cpu_s / c_none:.2f}x)")


def speed(files: list[Path], tmp: Path) -> None:
    """Ingest time with and without VO on other files (default: benchmarks/ingest.py's cached 1080p30 video)."""
    for f in files:
        if not f.is_file():
            print(f"\n{f} not found (run benchmarks/ingest.py once to make it); speed check skipped")
            continue
        videos = folder_with(f, tmp / "speed")
        nones = [run_ingest(videos, tmp / "speed_none", poses="none") for _ in range(2)]
        t_none, c_none = min(r[2] for r in nones), min(r[3] for r in nones)
        runs = [run_ingest(videos, tmp / "speed_vo", poses="vo") for _ in range(2)]
        row, t_vo, c_vo = runs[0][0], min(r[2] for r in runs), min(r[3] for r in runs)
        print(f"\nspeed {f.name}: ingest {t_vo:.2f} s with VO ({row.pose_source}, {row.poses_valid} of "
              f"{row.frames_kept} kept frames posed) vs {t_none:.2f} s without = {t_vo / t_none:.2f}x (target <= 1.5x; "
              f"CPU {c_vo / c_none:.2f}x)")


def memory(video: Path, frames_at_least: int = 800) -> None:
    """What VO holds per tracked frame as a recording goes on (tracemalloc, after the refinement's
    windows finish), against the tracks of one frame, which keeping every frame's would add. The
    synthetic recording is fed again and again for ``frames_at_least`` frames (a longer recording;
    each jump back is a failure and a new segment): what stays for a frame shows only once it is
    well behind the tracking."""
    import tracemalloc

    import av

    from playful.ingest.calibration import load_calibration
    from playful.ingest.frame_telemetry import recording_telemetry
    from playful.ingest.imu_rotation import imu_rotation_source
from playful.ingest.vo import VOOptions, make_odometry

    cam = load_calibration(video.with_suffix(".intrinsics.json"))
    with av.open(str(video)) as container:
        once = [(f.to_ndarray(format="gray"), float(f.time)) for f in container.decode(video=0)]
    length = once[-1][1] + 0.1
    repeats = -(-frames_at_least // len(once))
    frames = [(g, t + r * length) for r in range(repeats) for g, t in once]
    rotation = imu_rotation_source(recording_telemetry([video], [0.0]))
    print(f"\nmemory ({video.name} {repeats} times over, {len(frames)} tracked frames)")
    for imu in (True, False):
        vo = make_odometry(cam, VOOptions(use_imu=imu), (lambda t: rotation(t % length)) if imu else None)
        held, tracks = {}, []
        tracemalloc.start()
        for i, (gray, t) in enumerate(frames):
            vo.add(gray, t)
            tracks.append(vo.frames[-1].ids.nbytes + vo.frames[-1].xn.nbytes if vo.frames[-1].ids is not None else 0)
            if i >= len(frames) // 4 and i % 25 == 0:
                for fut in getattr(getattr(vo, "refinement", None), "_running", []):
                    fut.result()  # the worker's windows in flight are not what stays
                held[i] = tracemalloc.get_traced_memory()[0]
        tracemalloc.stop()
        vo.finish()
        grow = float(np.polyfit(list(held), list(held.values()), 1)[0])  # the trend; maps and landmarks come and go
        kept = grow + np.median(tracks)
        print(f"  VO {'with' if imu else 'without'} IMU: grows by {grow / 1e3:.2f} kB per tracked frame "
              f"({grow * 15 * 3600 / 1e6:.0f} MB an hour at 15 fps); keeping every frame's tracks: "
              f"{kept / 1e3:.2f} kB ({kept / max(grow, 1):.1f}x)")


def pooled_table(results: dict, times: dict, label: str) -> None:
    print(f"\npooled over {label} (targets: median <= 3 deg IMU / 5 no IMU, p90 <= 10, invalid < 5 %, scale <= 0.2)")
    for (kind, use_imu), ms in results.items():
        t_vo, t_none, c_vo, c_none = times[kind, use_imu]
        print(f"  {kind:4s} {'IMU   ' if use_imu else 'no IMU'} {pooled(ms)} | ingest {t_vo / t_none:.2f}x without VO"
              f" (CPU {c_vo / c_none:.2f}x)")


def synthetic_set(root: Path, tmp: Path) -> tuple[dict, dict]:
    """Per-recording figures of one set of play/ and push/ recordings; (metrics, times) per (kind, imu)."""
    results: dict = {}
    times: dict = {}  # (kind, imu) -> [wall with VO, wall without, CPU with, CPU without]
    for kind in ("play", "push"):
        for video in sorted((root / kind).rglob("GX01*.MP4")):
            nones = [run_ingest(video, tmp / "c_none", poses="none") for _ in range(2)]
            t_none, c_none = min(r[2] for r in nones), min(r[3] for r in nones)
            for use_imu in (True, False):
                _, frames, t_vo, c_vo = run_ingest(video, tmp / "c_vo", poses="vo", vo_imu=use_imu)
                m = evaluate(video, frames)
                results.setdefault((kind, use_imu), []).append(m)
                tv = times.setdefault((kind, use_imu), [0.0, 0.0, 0.0, 0.0])
                tv[:] = [tv[0] + t_vo, tv[1] + t_none, tv[2] + c_vo, tv[3] + c_none]
                print(f"{kind:4s} {video.parent.name}/{video.name} {'IMU   ' if use_imu else 'no IMU'} {fmt(m)} | "
                      f"ingest {t_vo / t_none:.2f}x ({t_vo:.2f} s vs {t_none:.2f} s without VO)", flush=True)
    return results, times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--videos", type=Path, default=None,
                    help="folder with play/ and push/ synth recordings (several --seeds: seed<N>/play, ...); "
                         "made where missing")
    ap.add_argument("--recordings", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1],
                    help="synth seeds: one set of recordings each (several: in seed<N>/ under --videos)")
    ap.add_argument("--video-fps", type=float, default=10.0,
                    help="frame rate of the synthetic recordings made (a camera's 30: VO then tracks a subset)")
    ap.add_argument("--speed-files", type=Path, nargs="*",
                    default=sorted((Path(tempfile.gettempdir()) / "playful-bench").glob("h264-1080p-*.mp4"))[:1]
                    or [Path(tempfile.gettempdir()) / "playful-bench" / "h264-1080p-360f.mp4"],
                    help="other videos to time (default: benchmarks/ingest.py's cached 1080p H.264 one)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="playful-vo-"))
    root = args.videos or tmp / "videos"
    load_kernels()
    every: tuple[dict, dict] = ({}, {})
    per_seed: dict = {}  # (kind, imu) -> [(p90, invalid %) per seed]
    for seed in args.seeds:
        folder = set_folder(root, seed, args.seeds)
        make_videos(folder, args.recordings, args.seconds, seed, args.video_fps)
        if len(args.seeds) > 1:
            print(f"\n== seed {seed} ({folder})")
        results, times = synthetic_set(folder, tmp)
        pooled_table(results, times, f"the recordings of seed {seed}")
        for key, ms in results.items():
            d, _, invalid = pool(ms)
            per_seed.setdefault(key, []).append((pct(d, 90), 100 * invalid))
            every[0].setdefault(key, []).extend(ms)
            total = every[1].setdefault(key, [0.0, 0.0, 0.0, 0.0])
            total[:] = [a + b for a, b in zip(total, times[key])]
    if len(args.seeds) > 1:
        pooled_table(*every, f"all {len(args.seeds)} seeds")
        print("  per seed (" + " ".join(str(s) for s in args.seeds) + "): p90 deg | invalid %")
        for (kind, use_imu), rows in per_seed.items():
            print(f"  {kind:4s} {'IMU   ' if use_imu else 'no IMU'} " + " ".join(f"{p:5.1f}" for p, _ in rows)
                  + " | " + " ".join(f"{i:4.1f}" for _, i in rows))
    for name, about in REAL_FILES.items():
        real_file(tmp, FIXTURES / name, about)
    # (not karma.mp4: after each jump back its map restarts as slowly as at the start, over a far
    # landscape, and half its frames go unposed, so its ratio says little about a longer flight)
    print("\na longer recording: max-heromode.mp4's video remuxed 4 times in a row (no telemetry)")
    long_recording(tmp, FIXTURES / "max-heromode.mp4")
    speed(args.speed_files, tmp)
    memory(sorted((set_folder(root, args.seeds[0], args.seeds) / "play").rglob("GX01*.MP4"))[0])
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
