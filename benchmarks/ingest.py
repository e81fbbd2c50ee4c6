"""Ingest decode throughput and memory, against plain threaded decoding in the same run.

    python benchmarks/ingest.py               # 1080p H.264 (B-frames) and HEVC, 12 s each
    python benchmarks/ingest.py --seconds 6   # quicker
    python benchmarks/ingest.py --files a.MP4 b.MP4   # time real files instead

Test videos are made once and cached in /tmp/playful-bench (GoPro-like: 1080p30,
textured panning content with grain, x264 preset fast crf 18 with B-frames, about
30-60 Mbit/s; x265 10-bit). For each file it prints frames/s of

* decode-only: every frame decoded, threaded, nothing else (the baseline);
* ``kept_frames`` at fps=5, size=256, with and without ``skip_nonref``;

and their ratios to decode-only; then the conversion of one frame (swscale area
in one pass vs full-size BGR + cv2.INTER_AREA) and the peak RSS of a subprocess
running ``kept_frames`` on a short and a 2x longer file. Targets: >= 0.9x
decode-only, >= 1.2x with skipping on B-frame video; memory flat in length, < 1.5 GB.
Then the whole ``play ingest`` of each file (Parquet included) against decode-only,
and with ``--poses vo`` against without (target: VO adds at most 50 %; these test
videos have no gpmd track, so it is vision-only VO; ``benchmarks/vo.py`` times
the IMU-aided mode on synthetic and real GoPro files), its peak memory for the short
and the long file, and two recordings with one worker against two.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import av
import cv2
import numpy as np

from playful.ingest.decode import DecodeStats, kept_frames, output_size

CACHE = Path("/tmp/playful-bench")
SIZE = (1920, 1080)
ENCODERS = {
    # x264 preset fast keeps 3 B-frames (b-pyramid: 2 of every 3 are non-reference)
    "h264": ("libx264", "yuv420p", {"preset": "fast", "crf": "18", "g": "30"}),
    # GoPro HERO9+ style 10-bit HEVC; ultrafast so the file is made in reasonable time
    "hevc": ("libx265", "yuv420p10le", {"preset": "ultrafast", "crf": "16", "g": "30",
                                        "x265-params": "log-level=error:bframes=3"}),
}


@dataclass(frozen=True)
class FileTiming:
    path: str
    mode: str  # "decode-only", "kept", "kept+skip"
    frames: int  # frames of the video (decoded + skipped)
    kept: int
    seconds: float

    @property
    def fps(self) -> float:
        return self.frames / self.seconds


# ---- test videos ---------------------------------------------------------------------


def _texture(h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """(h, w, 3) uint8 multi-scale noise: detail at every scale, like foliage or carpet."""
    out = np.zeros((h, w, 3), np.float32)
    for step, amp in ((128, 90), (32, 60), (8, 40), (2, 25)):
        small = rng.random((h // step + 2, w // step + 2, 3), dtype=np.float32)
        out += amp * cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    return np.clip(out - out.mean() + 128, 0, 255).astype(np.uint8)


def make_video(codec: str, seconds: float, fps: int = 30) -> Path:
    """A cached 1080p test video: panning texture plus grain that motion search cannot predict."""
    n = int(seconds * fps)
    path = CACHE / f"{codec}-{SIZE[1]}p-{n}f.mp4"
    if path.exists():
        return path
    CACHE.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    w, h = SIZE
    tex = _texture(h + n + 8, w + 3 * n + 8, rng)
    grain = [rng.normal(0, 7, (h, w, 3)).astype(np.int16) for _ in range(7)]  # 7: no match within refs
    encoder, pix_fmt, options = ENCODERS[codec]
    tmp = path.with_suffix(".partial")
    with av.open(str(tmp), "w", format="mp4") as out:
        s = out.add_stream(encoder, rate=fps)
        s.width, s.height, s.pix_fmt, s.options = w, h, pix_fmt, options
        for i in range(n):
            img = tex[i: i + h, 3 * i: 3 * i + w].astype(np.int16) + grain[i % 7]
            frame = av.VideoFrame.from_ndarray(np.clip(img, 0, 255).astype(np.uint8), format="rgb24")
            frame.pts = i
            out.mux(s.encode(frame))
        out.mux(s.encode(None))
    tmp.replace(path)
    return path


def describe(path: Path) -> str:
    with av.open(str(path)) as c:
        v = c.streams.video[0]
        seconds = float(v.duration * v.time_base)
        mbit = path.stat().st_size * 8 / seconds / 1e6
        return f"{path.name}: {v.codec_context.name} {v.codec_context.format.name} {v.width}x{v.height}, " \
               f"{v.frames} frames, {seconds:.1f} s, {mbit:.0f} Mbit/s"


# ---- timing --------------------------------------------------------------------------


def decode_only(path: Path) -> FileTiming:
    start = time.perf_counter()
    with av.open(str(path)) as c:
        stream = c.streams.video[0]
        stream.thread_type = "AUTO"
        frames = sum(1 for _ in c.decode(stream))
    return FileTiming(str(path), "decode-only", frames, 0, time.perf_counter() - start)


def time_file(path: Path, *, fps: float = 5, size: int = 256, skip_nonref: bool = True) -> FileTiming:
    """Time ``kept_frames`` over one file (JPEGs made and dropped)."""
    stats = DecodeStats()
    start = time.perf_counter()
    for _ in kept_frames([path], fps=fps, size=size, stats=stats, skip_nonref=skip_nonref):
        pass
    seconds = time.perf_counter() - start
    return FileTiming(str(path), "kept+skip" if skip_nonref else "kept", stats.decoded + stats.skipped,
                      stats.kept, seconds)


def best_of(fn, repeats: int) -> FileTiming:
    return min((fn() for _ in range(repeats)), key=lambda t: t.seconds)


def conversion_ms(path: Path, size: int = 256, frames: int = 20) -> tuple[float, float]:
    """ms per frame: swscale scale+convert in one pass vs full-size BGR then cv2.resize."""
    with av.open(str(path)) as c:
        decoded = [f for _, f in zip(range(frames), c.decode(video=0))]
    w, h = output_size(decoded[0].width, decoded[0].height, size)
    t0 = time.perf_counter()
    for f in decoded:
        f.reformat(w, h, format="bgr24", interpolation="AREA").to_ndarray()
    t1 = time.perf_counter()
    for f in decoded:
        cv2.resize(f.to_ndarray(format="bgr24"), (w, h), interpolation=cv2.INTER_AREA)
    t2 = time.perf_counter()
    return 1000 * (t1 - t0) / frames, 1000 * (t2 - t1) / frames


def peak_rss_mb(path: Path, skip_nonref: bool = True) -> float:
    """Peak resident memory of a fresh process that runs kept_frames over ``path``.

    Linux's ru_maxrss carries the forking parent's peak across exec, so the child
    reads its own high-water mark (VmHWM) where /proc has it.
    """
    code = ("import resource, sys; from playful.ingest.decode import kept_frames\n"
            f"for _ in kept_frames([{str(path)!r}], fps=5, size=256, skip_nonref={skip_nonref}): pass\n"
            "try:\n"
            "    print(next(l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')))\n"
            "except OSError:\n"
            "    print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, timeout=3600)
    return int(out.stdout.split()[-1]) / 1024  # KiB


def ingest_run(files: list[Path], *, workers: int, fps: float = 5, size: int = 256,
               decode_threads: int = 0, poses: str = "auto") -> tuple[float, int, str]:
    """(seconds, kept frames, pose source) of a whole ``play ingest`` (decode, select, resize, JPEG, Parquet)."""
    from playful.ingest import IngestConfig, ingest

    with tempfile.TemporaryDirectory() as tmp:
        videos = Path(tmp) / "videos"
        videos.mkdir()
        for f in files:
            os.link(f, videos / f.name)  # same bytes, no copy
        start = time.perf_counter()
        summary = ingest(IngestConfig(videos=videos, out=Path(tmp) / "catalog", fps=fps, size=size, workers=workers,
                                      decode_threads=decode_threads, poses=poses))
        seconds = time.perf_counter() - start
    assert not summary.failed, summary.failed
    return seconds, summary.frames, ",".join(sorted({str(r.pose_source) for r in summary.rows}))


def ingest_peak_rss_mb(path: Path) -> float:
    """Peak resident memory (MB) of a fresh process running a whole ingest of one file."""
    code = ("import sys, tempfile, pathlib, os\n"
            "from playful.ingest import IngestConfig, ingest\n"
            "d = pathlib.Path(tempfile.mkdtemp()); (d / 'v').mkdir()\n"
            f"os.link({str(path)!r}, d / 'v' / {path.name!r})\n"
            "ingest(IngestConfig(videos=d / 'v', out=d / 'c', workers=1))\n"
            "print(next(l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, timeout=3600)
    return int(out.stdout.split()[-1]) / 1024


def report_ingest(path: Path, base: FileTiming, repeats: int) -> tuple[float, float]:
    """Whole ingest without poses against decode-only, then with visual odometry against without."""
    seconds, kept, _ = min(ingest_run([path], workers=1, poses="none") for _ in range(repeats))
    ratio = (base.frames / seconds) / base.fps
    print(f"  whole ingest {base.frames / seconds:7.1f} frames/s  ({kept} kept, Parquet written, {seconds:.2f} s)"
          f"  ratio {ratio:.2f}x")
    vo_seconds, _, source = min(ingest_run([path], workers=1, poses="vo") for _ in range(repeats))
    print(f"  with --poses vo ({source}) {vo_seconds:.2f} s: {vo_seconds / seconds:.2f}x the ingest without poses"
          f" (target <= 1.5x)")
    return ratio, vo_seconds / seconds


def report_workers(seconds_long: float) -> None:
    """Two recordings of (almost) equal length: one worker vs two."""
    a, b = make_video("h264", seconds_long), make_video("h264", seconds_long + 1 / 30)
    one, *_ = ingest_run([a, b], workers=1, poses="none")
    one_thread, *_ = ingest_run([a, b], workers=1, decode_threads=1, poses="none")
    two, *_ = ingest_run([a, b], workers=2, poses="none")  # each worker decodes with cores / 2 threads
    print(f"two recordings: 1 worker {one:.2f} s, 1 worker with 1 decoder thread {one_thread:.2f} s, "
          f"2 workers {two:.2f} s")
    print(f"  2 workers vs 1 worker: {one / two:.2f}x (decoding is already threaded within one worker); "
          f"vs 1 single-threaded worker: {one_thread / two:.2f}x")


# ---- report --------------------------------------------------------------------------


def report_file(path: Path, repeats: int) -> dict:
    print(describe(path))
    base = best_of(lambda: decode_only(path), repeats)
    rows = {"decode-only": base}
    for skip in (False, True):
        t = best_of(lambda skip=skip: time_file(path, skip_nonref=skip), repeats)
        rows[t.mode] = t
    for mode, t in rows.items():
        print(f"  {mode:12s} {t.fps:7.1f} frames/s  ({t.frames} frames, {t.kept} kept, {t.seconds:.2f} s)"
              f"  ratio {t.fps / base.fps:.2f}x")
    ratios = {mode: round(t.fps / base.fps, 3) for mode, t in rows.items()}
    whole, vo = report_ingest(path, base, repeats)
    ratios["whole ingest"], ratios["vo / no poses"] = round(whole, 3), round(vo, 3)
    return ratios


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=12.0, help="length of each test video")
    ap.add_argument("--repeats", type=int, default=2, help="best of this many runs per case")
    ap.add_argument("--files", nargs="*", type=Path, help="time these files instead of making test videos")
    ap.add_argument("--workers-only", action="store_true", help="only the one-vs-two-workers figure")
    args = ap.parse_args()
    if args.workers_only:
        report_workers(args.seconds)
        return
    files = args.files or [make_video(codec, args.seconds) for codec in ENCODERS]
    ratios = {Path(f).name: report_file(Path(f), args.repeats) for f in files}
    swscale, opencv = conversion_ms(Path(files[0]))
    print(f"conversion of one kept frame to {output_size(*SIZE, 256)}: swscale area {swscale:.1f} ms, "
          f"to_ndarray + cv2.INTER_AREA {opencv:.1f} ms (ratio {opencv / swscale:.2f}x)")
    if not args.files:
        short, long = make_video("h264", args.seconds / 2), make_video("h264", args.seconds)
        a, b = peak_rss_mb(short), peak_rss_mb(long)
        print(f"peak RSS, kept_frames: {args.seconds / 2:.0f} s file {a:.0f} MB, {args.seconds:.0f} s file {b:.0f} MB"
              f" (ratio {b / a:.2f}x)")
        a, b = ingest_peak_rss_mb(short), ingest_peak_rss_mb(long)
        print(f"peak RSS, whole ingest: {args.seconds / 2:.0f} s file {a:.0f} MB, {args.seconds:.0f} s file {b:.0f} MB"
              f" (ratio {b / a:.2f}x)")
        report_workers(args.seconds)
    print(json.dumps(ratios))


if __name__ == "__main__":
    main()
