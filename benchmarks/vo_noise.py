"""Judge a VO change against the VO's own noise: the same recordings replayed with other RANSAC draws.

    python benchmarks/vo_noise.py --videos /tmp/vo-sets --json base.json   # 7 synthetic sets, 6 draws, no IMU
    python benchmarks/vo_noise.py --videos /tmp/vo-sets --baseline base.json   # after a change, against it
    python benchmarks/vo_noise.py --seeds 1 2 --draws 3 --imu   # quicker; with IMU rotations too

On 2 cores the first line takes about 6 minutes: 3 to make the sets (kept in
``--videos`` for the next run), half a minute to capture the VO's input, 2 for
the replays.

Why: without IMU, one synthetic set's figures move by several degrees with a change
that only alters which RANSAC samples are drawn (``benchmarks/vo.py``'s docstring
has an example), so one set's p90 cannot tell a better VO from a luckier one. Each
draw here (``VOOptions.seed``) is another, equally likely run of the same VO on the
same frames: it reseeds the VO's own solvers and hands OpenCV's RANSAC and USAC
(homography, essential matrix, PnP) the points in another order, so that they draw
other samples too. A change is worth keeping when it moves the pooled count of bad
steps (direction error over 10 deg, among the moving steps of all recordings of a
kind) by more than its spread over the draws, and makes no set worse in every draw.
Any change to the VO's input (another tracker setting, another point set) also
changes OpenCV's samples, which is why the draws must reach them: reseeding only the
VO's own solvers gave a spread a sixth as wide (no IMU, seven sets, six draws, at db9a96a: play
93-103 bad steps against 100-164 with the draws reaching OpenCV), and changes looked better or
worse than they were.

How: each recording, made as ``benchmarks/vo.py`` makes them (under ``--videos``:
seed<N>/play and seed<N>/push with several ``--seeds``), is ingested once with
``--poses vo`` while the grey frames and IMU rotations the VO is offered are
recorded. ``VisualOdometry`` then runs on them again for every draw, with the
ingest's pacing (``Tracker.wants``) and options: draw 0 gives the ingest's poses.
The replays run in ``--workers`` processes. Figures are those of ``benchmarks/vo.py``
(steps where the true camera moves more than 1 cm between kept frames), and the bad
steps are also counted by true step length: without IMU, on the seven default sets,
30 % of play's and 18 % of push's 1-2 cm steps are bad, against 6 and 2 % of those
over 8 cm (short steps have the least parallax, so small rotation errors turn them).
Measured at 0bfbf37 (six draws): play 80-145 bad steps (mean 104.5) of about 1030, push
21-32 (25.5) of 468; pooled p90 7.1-18.0 and 6.1-7.5 deg.

The default sets are 10 fps video, which the VO tracks frame by frame. A camera's 30 fps
(``--video-fps 30``, the same seeds: other recordings) makes the VO track a subset, at
``--vo-fps``: at 10 (the ingest's default without IMU) play 77-109 bad steps (mean 88.8) of
about 1040, pooled p90 7.4-10.8 deg, push 22-35 (26.3), p90 6.4-8.7; at 15, play 108-124
(114.5), p90 10.3-13.9, push 37-53 (47.2), p90 8.1-11.6 (six draws, measured at 98ac71b).
On sets 8-10 (``--seeds 8 9 10``, not used to choose): play 29-52 (43.2) against 42-69 (53.7),
push 21-29 (25.5) against 23-33 (28.0).

Edge normals in the refinement (session 11; invalid frames unchanged, IMU poses bit-identical),
mean bad steps before -> after:

    sets                      draws   play             push
    10 fps, 1-7               8       104.2 -> 94.4    24.8 -> 16.6
    10 fps, 8-10 (holdout)    16       43.6 -> 43.3    27.1 -> 26.2
    30 fps, 1-7               6        89.0 -> 83.8    26.3 -> 14.5
    30 fps, 8-10 (holdout)    6        41.3 -> 36.3    25.5 -> 26.2

and then with E's rotation by decomposition (440be40, 6 % less VO CPU): play 94.4, 83.0, 39.8,
34.2; push 16.5, 17.7, 26.1, 24.8 (the same rows).

Dropping edge points at detection instead helped push as much (30 fps: 14.8) but raised
play's invalid frames to 4.1-5.6 %, and made play on the 30 fps sets worse (109.8): in a
plain room the edges are most of what constrains the rotation.

Tracking's local bundle adjustment (session 12: the latest 20 frames every 5, tracking going on
from the result; play's invalid frames, in the table's order, 3.89 -> 3.94, 2.60 -> 2.60,
3.32 -> 3.24, 3.00 -> 3.02 %), mean bad steps before -> after, and draws whose pooled p90 is at
most 10 deg:

    sets                      draws   play                     push
    10 fps, 1-7               8        94.4 -> 76.8 (6 -> 8)   16.5 -> 10.2 (8 -> 8)
    10 fps, 8-10 (holdout)    16       39.8 -> 40.4 (12 -> 13)  26.1 -> 21.8 (2 -> 4)
    30 fps, 1-7               6        83.0 -> 75.7 (5 -> 6)   17.7 -> 13.2 (6 -> 6)
    30 fps, 8-10 (holdout)    6        34.2 -> 38.0 (6 -> 5)   24.8 -> 21.7 (1 -> 2)

It costs time: the no-IMU ingest of max-heromode.mp4 went from 1.49x to 1.96x the plain one.
Tracking on a thread of its own, the two bundle adjustments no longer waiting for each other,
and cheaper block sums (poses unchanged: these tables, with and without IMU, to the step) then
took it from 2.4-2.8x to 1.9-2.2x in the same runs (a busier machine than the 1.96x), and the
replays' VO CPU from 29.9 to 26.0 ms per kept frame. The bundle adjustment's blocks from one
product and its Schur product by bands (session 14: the same method, other rounding) moved the
bad steps within the spread: play 80.0 -> 77.9 and push 10.1 -> 10.1 (10 fps sets 1-7, 8 draws),
play 38.8 -> 38.4 and push 20.5 -> 22.0 (sets 8-10, 8 draws). The CPU figure here is only
comparable between runs made close together: this machine's speed drifts by a third over hours.
Compare CPU by replaying one feed with both checkouts, alternating (max-heromode.mp4's: 0.87x).
Its blocks in numba's kernels (session 15, ``bundle_kernels``: the same sums in another order)
moved them within the spread again: play 77.9 -> 78.4 and push 10.1 -> 10.1 (1-7, 8 draws),
38.4 -> 38.8 and 22.0 -> 20.5 (8-10, 8 draws), 83.5 -> 79.2 and 14.2 -> 14.2 (30 fps, 4 draws);
and the known-rotation centre's RANSAC compiled too: play 78.4 -> 79.5, 38.8 -> 39.0, 79.2 -> 76.8,
push 10.1 -> 10.1, 20.5 -> 21.6, 14.2 -> 14.2 (the same rows), VO CPU 14.6 -> 13.5 ms per kept
frame (runs made within the hour).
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
from playful.ingest.vo.feeder import VO_FPS_NO_IMU, VOFeeder  # noqa: E402
from playful.ingest.vo.metrics import pose_metrics  # noqa: E402
from playful.ingest.vo.odometry import VisualOdometry, VOOptions  # noqa: E402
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
        into.append((self.vo.cam, self.vo.opt, (gray.copy(), float(time), kept),
                     None if self.vo.imu is None else self.vo.imu(float(time))))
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
    vo = VisualOdometry(c.camera, dataclasses.replace(c.options, use_imu=imu, seed=draw),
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
            print(f"    {kind}: " + "; ".join(
                f"{band_name(j)} {b:.1f}/{n:.0f} ({100 * b / max(n, 1):.1f} %)" for j, (b, n) in enumerate(zip(bad, steps))))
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
