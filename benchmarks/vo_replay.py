"""Replay the VO on fixed recordings and write every pose, so that two checkouts can be compared to the bit.

    python benchmarks/vo_replay.py --videos /tmp/vo-replay --out after.npz
    PYTHONPATH=/path/to/other/checkout python benchmarks/vo_replay.py --videos /tmp/vo-replay --out before.npz
    python benchmarks/vo_replay.py --compare before.npz after.npz

What it measures: nothing about accuracy (``benchmarks/vo.py`` and ``vo_noise.py`` do that).
It runs ``--poses vo`` as the ingest does, through ``VOFeeder`` (the decoder's pacing, the
tracking and pose threads), with and without IMU rotations, on the real GoPro fixtures
(``tests/fixtures/gopro``: ``karma.mp4`` with GYRO only, ``max-heromode.mp4`` with CORI and
IORI) and on small synthetic sets (``--seeds``, play and push). Then, on two small synthetic
play recordings, it drives the odometry directly through what the ingest rarely meets: a white
wall (failures, a new segment), a still stretch (the same frame again), and, with IMU, gaps in
the IMU's rotations (the vision-only fallbacks). The synthetic recordings are made under
``--videos`` where missing and reused after, so both checkouts read the same files. For every
frame the VO was offered it stores the pose, validity, quality and segment, plus the pose
label and lens verdict, and prints one sha256 per recording and mode.

How to read it: ``--compare`` says, per recording and mode, whether every array is
identical (``np.array_equal``, NaN equal to NaN): a refactoring must leave all of them so.
A difference names the first frame where the poses part.

With ``PYTHONPATH`` set, the VO comes from there (a checkout to compare against); otherwise
from the checkout this script is in. The first line printed says which.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

if not os.environ.get("PYTHONPATH"):  # otherwise the checkout named there is the one measured
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import playful  # noqa: E402
from playful.ingest.calibration import load_calibration  # noqa: E402
from playful.ingest.config import IngestConfig  # noqa: E402
from playful.ingest.decode import kept_frames, probe  # noqa: E402
from playful.ingest.discover import Recording  # noqa: E402
from playful.ingest.frame_telemetry import recording_telemetry  # noqa: E402
from playful.ingest.imu_rotation import imu_rotation_source
from playful.ingest.vo import VOOptions, make_odometry  # noqa: E402
from playful.ingest.vo_feeder import VOFeeder  # noqa: E402

FIXTURES = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "gopro"
REAL_FILES = ("karma.mp4", "max-heromode.mp4")
STRESS = ((4, "office"), (5, "garage"))  # (seed, room) of the recordings driven directly
WALL, STILL = (0.45, 0.5), (0.75, 0.95)  # shares of a stress recording: white frames, then one frame again
IMU_GAPS_S = ((2.0, 2.6), (8.0, 9.5))    # no IMU rotation in these intervals (s)


def make_sets(root: Path, seeds: list[int], seconds: float) -> list[Path]:
    """One play and one push recording (640x480, 10 fps) per seed under ``root``, made where missing."""
    from playful.synth import SynthConfig, synth

    videos = []
    for seed in seeds:
        for kind in ("play", "push"):
            out = root / f"seed{seed}" / kind
            if not out.is_dir():
                synth(SynthConfig(out=out, kind=kind, recordings=1, seconds=seconds, fps=10.0, size=(640, 480),
                                  workers=1, seed=seed))
            videos += sorted(out.rglob("GX01*.MP4"))
    return videos


def make_stress(root: Path) -> list[Path]:
    """The directly driven recordings (320x240, 10 fps, 20 s), made where missing."""
    from playful.synth import SynthConfig, synth

    videos = []
    for seed, env in STRESS:
        out = root / f"stress{seed}"
        if not out.is_dir():
            synth(SynthConfig(out=out, kind="play", recordings=1, seconds=20.0, fps=10.0, size=(320, 240),
                              workers=1, seed=seed, env=(env,)))
        videos.append(out / env / "GX010001.MP4")
    return videos


def stress_frames(video: Path) -> list[tuple[np.ndarray, float]]:
    """The recording's grey frames with a white wall and a still stretch put in."""
    import av

    with av.open(str(video)) as container:
        frames = [(f.to_ndarray(format="gray"), float(f.time)) for f in container.decode(video=0)]
    n = len(frames)
    for i in range(int(WALL[0] * n), int(WALL[1] * n)):
        frames[i] = (np.full_like(frames[i][0], 250), frames[i][1])
    still = int(STILL[0] * n)
    for i in range(still + 1, int(STILL[1] * n)):
        frames[i] = (frames[still][0], frames[i][1])
    return frames


def with_gaps(rotation):
    return lambda t: None if any(a <= t < b for a, b in IMU_GAPS_S) else rotation(t)


def replay_direct(video: Path, imu: bool) -> dict[str, np.ndarray]:
    """The odometry's track of ``stress_frames`` (every other frame kept), driven without the feeder."""
    cam = load_calibration(video.with_suffix(".intrinsics.json"))
    rotation = with_gaps(imu_rotation_source(recording_telemetry([video], [0.0])))
    vo = make_odometry(cam, VOOptions(use_imu=imu), rotation if imu else None)
    for i, (gray, t) in enumerate(stress_frames(video)):
        if vo.tracker.wants(i % 2 == 0):
            vo.add(gray, t, i % 2 == 0)
    track = vo.finish()
    return {"times": track.times, "T_wc": track.T_wc, "valid": track.valid, "quality": track.quality,
            "segment": track.segment, "label": np.array("vo+imu" if track.imu else "vo"),
            "warning": np.array(repr(track.lens))}


def replay(video: Path, imu: bool, tmp: Path) -> dict[str, np.ndarray]:
    """The VO's poses at every frame it was offered, as ``play ingest --poses vo`` makes them."""
    info = probe([video])
    rec = Recording(id="replay", paths=(video,), env="replay", task="replay", name=video.stem)
    config = IngestConfig(videos=video, out=tmp, fps=5.0, size=64, poses="vo", vo_imu=imu, decode_threads=1)
    joined = recording_telemetry(rec.paths, info.chapter_offsets) if info.has_gpmd else None
    feeder = VOFeeder.create(rec, info, config, joined)
    offered: list[float] = []

    def track(frame, time: float, kept: bool) -> None:
        offered.append(float(time))
        feeder(frame, time, kept)

    try:
        for _ in kept_frames(rec.paths, fps=config.fps, size=config.size, info=info, threads=1, tracker=track,
                             track_fps=feeder.track_fps):
            pass
        poses = feeder.poses(np.array(offered))
    finally:
        feeder.close()
    return {"times": np.array(offered), "T_wc": poses.T_wc, "valid": poses.valid, "quality": poses.quality,
            "segment": poses.segment, "label": np.array(poses.source), "warning": np.array(poses.warning or "")}


def digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode() + str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
    return h.hexdigest()


def run(args: argparse.Namespace) -> None:
    print(f"playful from {Path(playful.__file__).parent}", flush=True)
    videos = [FIXTURES / name for name in REAL_FILES] + make_sets(args.videos, args.seeds, args.seconds)
    out: dict[str, np.ndarray] = {}
    runs = [(v, imu, False) for v in videos for imu in (True, False)]
    runs += [(v, imu, True) for v in make_stress(args.videos) for imu in (True, False)]
    with tempfile.TemporaryDirectory(prefix="playful-vo-replay-") as tmp:
        for video, imu, direct in runs:
            name = str(video.relative_to(FIXTURES if video.parent == FIXTURES else args.videos))
            arrays = replay_direct(video, imu) if direct else replay(video, imu, Path(tmp))
            key = f"{name}|{'imu' if imu else 'no_imu'}"
            out.update({f"{key}|{k}": v for k, v in arrays.items()})
            print(f"{key:40s} {arrays['label']!s:7s} {int(arrays['valid'].sum()):4d}/{len(arrays['valid']):<4d} "
                  f"valid, {len(np.unique(arrays['segment'][arrays['valid']]))} segments  {digest(arrays)}",
                  flush=True)
    np.savez(args.out, **out)
    print(f"written to {args.out}")


def compare(before: Path, after: Path) -> int:
    """Print, per recording and mode, whether every array is identical; the count that differ."""
    a, b = np.load(before), np.load(after)
    keys = sorted({k.rsplit("|", 1)[0] for k in a.files} | {k.rsplit("|", 1)[0] for k in b.files})
    differ = 0
    for key in keys:
        names = sorted({k for k in a.files + b.files if k.rsplit("|", 1)[0] == key})
        bad = [n.rsplit("|", 1)[1] for n in names if n not in a.files or n not in b.files
               or not np.array_equal(a[n], b[n], equal_nan=a[n].dtype.kind == "f")]
        if not bad:
            print(f"{key:40s} identical")
            continue
        differ += 1
        where = ""
        if f"{key}|T_wc" in a.files and f"{key}|T_wc" in b.files and a[f"{key}|T_wc"].shape == b[f"{key}|T_wc"].shape:
            parts = np.flatnonzero(np.any(a[f"{key}|T_wc"] != b[f"{key}|T_wc"], axis=(1, 2)))
            where = f"; poses part at frame {parts[0]}" if len(parts) else ""
        print(f"{key:40s} DIFFERS in {', '.join(bad)}{where}")
    print(f"{len(keys) - differ} of {len(keys)} recording modes identical")
    return differ


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--videos", type=Path, default=Path(tempfile.gettempdir()) / "playful-vo-replay",
                    help="folder of the synthetic sets (made where missing, reused after)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2], help="synthetic sets")
    ap.add_argument("--seconds", type=float, default=12.0, help="length of each synthetic recording made")
    ap.add_argument("--out", type=Path, help="write the poses here (.npz)")
    ap.add_argument("--compare", type=Path, nargs=2, metavar=("BEFORE", "AFTER"), help="compare two --out files")
    args = ap.parse_args()
    if args.compare:
        return 1 if compare(*args.compare) else 0
    if args.out is None:
        ap.error("give --out (to replay) or --compare BEFORE AFTER")
    run(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
