"""Judge a VO change against the VO's own noise: the same recordings replayed with other RANSAC draws.

    python benchmarks/vo_noise.py --videos /tmp/vo-sets --json base.json   # 7 synthetic sets, 6 draws, no IMU
    python benchmarks/vo_noise.py --videos /tmp/vo-sets --baseline base.json   # after a change, against it
    python benchmarks/vo_noise.py --seeds 1 2 --draws 3 --imu   # quicker; with IMU rotations too
    python benchmarks/vo_noise.py --seeds 8 9 10 --video-fps 30   # held-out sets, 30 fps video

On 2 cores the first line takes about 6 minutes: 3 to make the sets (kept in ``--videos``
for the next run), half a minute to capture the VO's input, 2 for the replays.

What it measures: without IMU, one synthetic set's figures move by several degrees with a
change that only alters which RANSAC samples are drawn, so one set's p90 cannot tell a
better VO from a luckier one. Each draw here (``VOOptions.seed``) is another, equally likely
run of the same VO on the same frames: it reseeds the VO's own solvers and hands OpenCV's
RANSAC and USAC (homography, essential matrix, PnP) the points in another order, so that
they draw other samples too (any change to the VO's input changes OpenCV's samples, so the
draws must reach them). Each recording, made as ``benchmarks/vo.py`` makes them (under
``--videos``: seed<N>/play and seed<N>/push with several ``--seeds``), is ingested once with
``--poses vo`` while the grey frames and IMU rotations the VO is offered are recorded; the
odometry then runs on them again for every draw, with the ingest's pacing
(``Tracker.wants``) and options (draw 0 gives the ingest's poses), in ``--workers`` processes.

How to read it: per draw, the pooled figures of each kind (steps where the true camera
moves more than 1 cm between kept frames, as in ``benchmarks/vo.py``): median and p90
direction error, bad steps (over ``BAD_DEG``), invalid frames, recordings whose p90 is over
``BAD_DEG``; the bad steps by true step length (short steps have the least parallax, so
small rotation errors turn them); each set's p90, '!' where it misses in every draw. A
change is worth keeping when it moves the pooled count of bad steps by more than its spread
over the draws (``--baseline`` says whether it lies outside the baseline's range), and makes
no set worse in every draw. Compare CPU only between runs made close together, at the same
``--workers``. Current figures: ``benchmarks/RESULTS.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
import os
import pickle
import shutil
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# the checkout this script is in, before an installed playful: comparing a change made in another
# worktree would otherwise measure whichever checkout the editable install points at
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import playful  # noqa: E402
from playful.ingest.poses import poses_at  # noqa: E402
from playful.ingest.trajectories import read_trajectory  # noqa: E402
from playful.ingest.vo_feeder import VO_FPS_NO_IMU, VOFeeder  # noqa: E402
from playful.ingest.vo.imu_aided import ImuAidedOdometry  # noqa: E402
from playful.ingest.vo.metrics import pose_metrics  # noqa: E402
from playful.ingest.vo.odometry import make_odometry  # noqa: E402
from playful.ingest.vo.options import VOOptions  # noqa: E402
from vo import make_videos, pct, pool, run_ingest, set_folder  # noqa: E402 - benchmarks/vo.py, beside this script

BAD_DEG = 10.0  # a step's direction error that counts as bad: the p90 target
LENGTH_BANDS_M = (0.01, 0.02, 0.04, 0.08, np.inf)  # true step lengths the bad steps are counted in


@dataclass
class Capture:
    """What the VO was fed during one recording's ingest, and the truth at its kept frames."""

    kind: str              # play or push
    set_seed: int
    camera: object
    options: VOOptions
    frames: list           # (grey frame at tracking size, time s, kept) in the order offered
    imu: list              # the IMU rotation source's answer at each frame's time (None without one)
    kept: np.ndarray       # kept-frame times
    T_true: np.ndarray
    v_true: np.ndarray


@contextmanager
def recording_vo_input(into: list):
    """Record every frame a ``VOFeeder`` is offered as ``(camera, options, (grey, time, kept), IMU rotation)``."""
    original = VOFeeder._observe  # every offered frame passes here, in order, before the tracker's pacing

    def observe(self, frame, time, kept):
        gray = frame if isinstance(frame, np.ndarray) else self._grey(frame)
        imu = isinstance(self.vo, ImuAidedOdometry)
        into.append((self.vo.cam, self.vo.opt, (gray.copy(), float(time), kept),
                     self.vo.rotation(float(time)) if imu else None))
        return original(self, gray, time, kept)

    VOFeeder._observe = observe
    try:
        yield
    finally:
        VOFeeder._observe = original


def capture(video: Path, kind: str, set_seed: int, tmp: Path, vo_fps: float = VO_FPS_NO_IMU) -> Capture:
    fed: list = []
    with recording_vo_input(fed):
        _, frames, _, _ = run_ingest(video, tmp / "capture", poses="vo", vo_imu=True, vo_fps=vo_fps)
    if not fed:
        raise SystemExit(f"{video}: the ingest offered the VO no frames")
    truth = poses_at(read_trajectory(video.with_suffix(".tum"), "tum"), times=np.array(frames["time"]),
                     source_indices=np.array(frames["source_index"]))
    return Capture(kind, set_seed, fed[0][0], fed[0][1], [f for _, _, f, _ in fed], [r for *_, r in fed],
                   np.array(frames["time"]), truth.T_wc, truth.valid)


CAPTURES: list[Capture] = []  # the parent's captures; each worker loads them from a file (_load)


def _load(path: Path) -> None:
    CAPTURES[:] = pickle.loads(path.read_bytes())


def replay(task: tuple[int, bool, int]) -> tuple[dict, float]:
    """(metrics, VO CPU seconds) of capture ``i`` replayed with or without IMU at draw ``draw``."""
    import cv2

    cv2.setNumThreads(1)  # one process per core already
    i, imu, draw = task
    c = CAPTURES[i]
    rotation = {t: R for (_, t, _), R in zip(c.frames, c.imu)}
    vo = make_odometry(c.camera, dataclasses.replace(c.options, use_imu=imu, seed=draw),
                       rotation.get if imu else None)
    cpu = time.process_time()
    for gray, t, kept in c.frames:
        if vo.tracker.wants(kept):
            vo.add(gray, t, kept)
    T, valid, _, segment = vo.finish().at(c.kept)
    cpu = time.process_time() - cpu
    return pose_metrics(T, valid, c.T_true, c.v_true, moving=0.01, segment=segment), cpu


def figures(metrics: list[dict], sets: list[int]) -> dict:
    """Pooled figures of one kind's recordings at one draw (``metrics`` aligned with ``sets``)."""
    d, _, invalid = pool(metrics)
    over = [pct(m.get("dir_errors", np.zeros(0)), 90) > BAD_DEG for m in metrics]
    lengths = np.concatenate([np.zeros(0)] + [m["step_lengths"] for m in metrics if "step_lengths" in m])
    band = np.digitize(lengths, LENGTH_BANDS_M[1:-1])  # 0 .. len(LENGTH_BANDS_M) - 2
    return {"median": pct(d, 50), "p90": pct(d, 90), "bad": int((d > BAD_DEG).sum()), "steps": len(d),
            "invalid": 100 * invalid, "recordings_over": int(sum(over)),
            "bad_by_length": [int((d[band == b] > BAD_DEG).sum()) for b in range(len(LENGTH_BANDS_M) - 1)],
            "steps_by_length": [int((band == b).sum()) for b in range(len(LENGTH_BANDS_M) - 1)],
            "set_p90": {str(s): pct(pool([m for m, t in zip(metrics, sets) if t == s])[0], 90)
                        for s in sorted(set(sets))}}


def summarise(results: dict, draws: list[int]) -> dict:
    """{mode: {kind: {figure: [value per draw]}, "cpu_ms_per_kept_frame": ...}} from
    {(capture, imu, draw): (metrics, CPU s)}."""
    out: dict = {}
    for imu in sorted({k[1] for k in results}):
        mode = out.setdefault("imu" if imu else "no_imu", {})
        cpu = sum(results[k][1] for k in results if k[1] == imu)
        kept = sum(len(CAPTURES[k[0]].kept) for k in results if k[1] == imu)
        mode["cpu_ms_per_kept_frame"] = 1000 * cpu / max(kept, 1)
        for kind in ("play", "push"):
            idx = [i for i, c in enumerate(CAPTURES) if c.kind == kind]
            per_draw = [figures([results[i, imu, dr][0] for i in idx], [CAPTURES[i].set_seed for i in idx])
                        for dr in draws]
            mode[kind] = {key: [f[key] for f in per_draw] for key in per_draw[0]}
            mode[kind]["set_p90"] = {s: [f["set_p90"][s] for f in per_draw] for s in per_draw[0]["set_p90"]}
    return out


def spread(values: list[float]) -> str:
    return f"mean {np.mean(values):.1f} ({min(values):g}-{max(values):g})"


def band_name(j: int) -> str:
    lo, hi = (100 * v for v in LENGTH_BANDS_M[j:j + 2])
    return f"{lo:g}-{hi:g} cm" if np.isfinite(hi) else f"over {lo:g} cm"


def marked(p90s: list[float]) -> str:
    """A set's mean p90 over the draws, with '!' where it misses the target in every draw."""
    return f"{np.mean(p90s):5.1f}{'!' if min(p90s) > BAD_DEG else ' '}"


def report(summary: dict, draws: list[int], sets: list[int], baseline: dict | None, workers: int) -> None:
    for mode, data in summary.items():
        n = {kind: sum(1 for c in CAPTURES if c.kind == kind) for kind in ("play", "push")}
        print(f"\n{mode.replace('_', ' ')}: {len(draws)} draws of {n['play']} play and {n['push']} push recordings "
              f"(sets {' '.join(map(str, sets))}); VO CPU {data['cpu_ms_per_kept_frame']:.2f} ms per kept frame "
              f"({workers} workers: compare CPU only at the same count)")
        print(f"  draw | {'play':^44s} | {'push':^44s}")
        print("       | " + " | ".join(["  med    p90  bad steps  invalid  rec p90>10"] * 2))
        for j, dr in enumerate(draws):
            cells = []
            for kind in ("play", "push"):
                f = data[kind]
                cells.append(f"{f['median'][j]:5.2f} {f['p90'][j]:6.2f} {f['bad'][j]:5d}/{f['steps'][j]:<5d}"
                             f" {f['invalid'][j]:5.1f} %  {f['recordings_over'][j]:3d}/{n[kind]:<3d}   ")
            print(f"  {dr:4d} | " + " | ".join(cells))
        for kind in ("play", "push"):
            f = data[kind]
            line = f"  {kind} bad steps over the draws: {spread(f['bad'])}"
            old = (baseline or {}).get(mode, {}).get(kind)
            if old:
                lo, hi = min(old["bad"]), max(old["bad"])
                where = ("below the baseline's range in every draw" if max(f["bad"]) < lo else
                         "above the baseline's range in every draw" if min(f["bad"]) > hi else
                         "within the baseline's spread")
                line += f"; baseline {spread(old['bad'])}: {where}"
            print(line)
        print("  bad steps by the true step length, mean over the draws:")
        for kind in ("play", "push"):
            bad, steps = (np.mean(data[kind][key], axis=0) for key in ("bad_by_length", "steps_by_length"))
            print(f"    {kind}: " + "; ".join(f"{band_name(j)} {b:.1f}/{n:.0f} ({100 * b / max(n, 1):.1f} %)"
                                          for j, (b, n) in enumerate(zip(bad, steps))))
        print(f"  p90 of each set (sets {' '.join(map(str, sets))}) in every draw; "
              f"'!' where over {BAD_DEG:g} in all draws")
        for kind in ("play", "push"):
            sp = data[kind]["set_p90"]
            old = (baseline or {}).get(mode, {}).get(kind, {}).get("set_p90", {})
            for j, dr in enumerate(draws):
                print(f"    {kind} draw {dr}: " + " ".join(f"{sp[str(s)][j]:5.1f} " for s in sets))
            print(f"    {kind} mean  : " + " ".join(marked(sp[str(s)]) for s in sets))
            if old:
                print(f"    {kind} before: " + " ".join(marked(old[str(s)]) if str(s) in old else "    - "
                                                       for s in sets))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--videos", type=Path, default=None,
                    help="folder of synth recordings as benchmarks/vo.py --videos (several --seeds: seed<N>/); "
                         "made where missing (default: a temporary folder)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6, 7], help="synth sets")
    ap.add_argument("--recordings", type=int, default=3, help="per kind and set, where a set is made")
    ap.add_argument("--seconds", type=float, default=20.0, help="length of each recording, where a set is made")
    ap.add_argument("--draws", type=int, default=6, help="RANSAC draws (VOOptions.seed 0, 1, ...)")
    ap.add_argument("--imu", action="store_true", help="also replay with IMU rotations")
    ap.add_argument("--video-fps", type=float, default=10.0,
                    help="frame rate of the synthetic recordings made (a camera's 30: VO then tracks a subset)")
    ap.add_argument("--vo-fps", type=float, default=VO_FPS_NO_IMU,
                    help="the VO's highest tracking rate (the ingest's --vo-fps; default: its rate without IMU, "
                         "which the IMU replays then also use)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--json", type=Path, help="write the figures here (a baseline for --baseline)")
    ap.add_argument("--baseline", type=Path, help="figures written before by --json: compare against them")
    args = ap.parse_args()
    baseline = json.loads(args.baseline.read_text())["modes"] if args.baseline else None
    tmp = Path(tempfile.mkdtemp(prefix="playful-vo-noise-"))
    root = args.videos or tmp / "videos"
    t0 = time.perf_counter()
    for seed in args.seeds:
        folder = set_folder(root, seed, args.seeds)
        make_videos(folder, args.recordings, args.seconds, seed, args.video_fps)
        for kind in ("play", "push"):
            for video in sorted((folder / kind).rglob("GX01*.MP4")):
                CAPTURES.append(capture(video, kind, seed, tmp, args.vo_fps))
    frames = sum(len(c.frames) for c in CAPTURES)
    print(f"playful from {Path(playful.__file__).parent}; captured {len(CAPTURES)} recordings ({frames} frames) "
          f"in {time.perf_counter() - t0:.0f} s", flush=True)
    draws = list(range(args.draws))
    tasks = [(i, imu, dr) for imu in ([False, True] if args.imu else [False]) for dr in draws
             for i in range(len(CAPTURES))]
    t0 = time.perf_counter()
    # spawned workers: forking after the ingests' threads (decoder, OpenCV's pool) can deadlock
    saved = tmp / "captures.pkl"
    saved.write_bytes(pickle.dumps(CAPTURES, protocol=pickle.HIGHEST_PROTOCOL))
    with multiprocessing.get_context("spawn").Pool(args.workers, _load, (saved,)) as workers:
        results = dict(zip(tasks, workers.map(replay, tasks, chunksize=1)))
    shutil.rmtree(tmp, ignore_errors=True)
    print(f"{len(tasks)} replays in {time.perf_counter() - t0:.0f} s")
    summary = summarise(results, draws)
    report(summary, draws, args.seeds, baseline, args.workers)
    if args.json:
        args.json.write_text(json.dumps({"sets": args.seeds, "draws": draws, "modes": summary}, indent=1))
        print(f"\nfigures written to {args.json}")


if __name__ == "__main__":
    sys.exit(main())
