"""Loader throughput on one core: ``readers.pairs`` against OpenCV decode alone and a naive pipeline.

    python benchmarks/loader.py                       # 4 shards x 2000 frames of 342x256 JPEG (q90)
    python benchmarks/loader.py --shards 2 --frames 500

Frames are rendered by the synth world (``--unique`` of them, cycled through the recordings) and
written as shards following ``playful.shards.format``: two recordings each span two shards, so the
first shard of each carries ``offset`` context copies. All in the same run, one thread:

- OpenCV ``imdecode`` of the same JPEGs (frames/s): each frame is decoded once and joins about two
  pairs, so the target is pairs/s >= 0.8 x (decode frames/s / 2);
- ``pairs(urls, shuffle=1000)`` (pairs/s);
- a plain webdataset pipeline with ``.decode("rgb8")`` (PIL) that keeps every decoded frame of a shard
  and joins anchors to partners by key at the shard's end: target ours >= 1.5x it.
"""

from __future__ import annotations

import argparse
import sys
import importlib.util
import json
import logging
import tempfile
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import torch
import webdataset as wds

from playful.shards.format import MTIME, SAMPLE_FIELDS, sample_key, shard_name
from playful.shards.readers import frames, pairs
from playful.synth import SynthConfig
from playful.synth.config import parse_size
from playful.synth.environments import make_scene
from playful.synth.motion import make_episode
from playful.synth.recording import intrinsics_for, recording_rngs
from playful.synth.render import Renderer
from playful.synth.scene import FrameState

sys.path.insert(0, str(Path(__file__).parent))
from shard_write import write_benchmark  # noqa: E402  (sibling benchmark)


def render_jpegs(n: int, size: tuple[int, int], quality: int = 90) -> list[bytes]:
    """``n`` synth play frames (RGB, ``size`` = (w, h)) as JPEG bytes."""
    config = SynthConfig(out=Path("unused"), size=size, env=("kitchen",))
    scene_rng, motion_rng = recording_rngs(config.seed, 1)
    scene = make_scene(config.env[0], "play", scene_rng)
    episode = make_episode(scene, "play", seconds=n / config.fps, fps=config.fps, rng=motion_rng)
    renderer = Renderer(scene, intrinsics_for(config))
    out = []
    for i in range(min(n, len(episode.times))):
        rgb = renderer.render(FrameState(episode.T_wc[i], episode.object_poses[i], float(episode.gripper[i])))
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
        out.append(buf.tobytes())
    return out


def sample_json(recording: str, t: int, n: int, offset: int, context: bool) -> bytes:
    valid = t < n - 1
    meta = {"key": sample_key(recording, t), "recording": recording, "recording_name": "GX010001",
            "env": "kitchen", "task": "play", "split": "train", "frame_index": t, "time": t / 10,
            "pose": [0, 0, 0, 0, 0, 0, 1], "pose_valid": True, "pose_segment": None,
            "action": [0.1, 0.0, 0.2] if valid else None,
            "raw_action": [0.01, 0.0, 0.02] if valid else None, "rot_delta": [0, 0, 0], "action_valid": valid,
            "gripper": 0.0, "partner": sample_key(recording, t + offset) if t + offset < n and not context else None,
            "offset": offset, "is_context": context}
    assert set(meta) == set(SAMPLE_FIELDS)
    return json.dumps(meta).encode()


def write_shards(folder: Path, jpegs: list[bytes], *, shards: int, frames_per_shard: int, offset: int) -> list[str]:
    """Recording k covers shards 2k and 2k+1; a shard followed by more of its recording gets context copies."""
    urls = []
    for i in range(shards):
        rec, half = f"{i // 2:04x}", i % 2
        n = frames_per_shard * min(2, shards - (i - half))  # the last recording may have one shard
        start, stop = half * frames_per_shard, (half + 1) * frames_per_shard
        rows = [(t, False) for t in range(start, stop)] + [(t, True) for t in range(stop, min(stop + offset, n))]
        path = folder / shard_name("train", i)
        # An int mtime, as the writer uses: a float one makes tarfile add a pax header to every member.
        with wds.TarWriter(str(path), mtime=int(MTIME)) as w:
            for t, context in rows:
                w.write({"__key__": sample_key(rec, t), "jpg": jpegs[(t + 7 * i) % len(jpegs)],
                         "json": sample_json(rec, t, n, offset, context)})
        urls.append(str(path))
    return urls


def shard_jpegs(urls: list[str]) -> list[bytes]:
    return [s["jpg"] for s in wds.DataPipeline(wds.SimpleShardList(urls), wds.tarfile_to_samples())]


def decode_rate(jpegs: list[bytes]) -> float:
    start = time.perf_counter()
    for data in jpegs:
        cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    return len(jpegs) / (time.perf_counter() - start)


def best_of(repeats: int, fn, *args):
    """Highest rate of ``repeats`` runs: the first run in a process also pays for growing the heap."""
    return max((fn(*args) for _ in range(repeats)), key=lambda r: r[0] if isinstance(r, tuple) else r)


def naive_pairs(samples):
    """Keep every decoded frame of the shard, join anchors to partners by key when the shard ends."""
    shard, decoded, anchors = None, {}, []
    for s in samples:
        if s["__url__"] != shard:
            yield from _join(decoded, anchors)
            shard, decoded, anchors = s["__url__"], {}, []
        decoded[s["__key__"]] = torch.from_numpy(s["jpg"]).permute(2, 0, 1)  # (3, H, W) view
        if s["json"]["partner"] is not None and not s["json"]["is_context"]:
            anchors.append((s["__key__"], s["json"]["partner"]))
    yield from _join(decoded, anchors)


def _join(decoded: dict, anchors: list):
    for key, partner in anchors:
        if partner in decoded:
            yield {"key": key, "image": decoded[key], "partner": partner, "partner_image": decoded[partner]}


def cv2_rgb8(key: str, data: bytes):
    """Stand-in for PIL's "rgb8" where Pillow is not installed: (H, W, 3) uint8 RGB via OpenCV."""
    if key.endswith("jpg"):
        return cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return None


def naive_pipeline(urls: list[str], decoder) -> wds.DataPipeline:
    return wds.DataPipeline(wds.SimpleShardList(urls), wds.tarfile_to_samples(), wds.decode(decoder),
                            naive_pairs, wds.shuffle(1000, seed=0))


def naive_decoder() -> tuple[object, str]:
    """webdataset's own "rgb8" decoder (Pillow); Pillow is not a project dependency, so without it
    the same naive pipeline decodes with OpenCV, a stricter baseline."""
    if importlib.util.find_spec("PIL") is not None:
        return "rgb8", "naive wds .decode('rgb8'):  "
    return cv2_rgb8, "naive wds, OpenCV decode:   "


def throughput(ds) -> tuple[float, int]:
    start, n = time.perf_counter(), 0
    for _ in ds:
        n += 1
    return n / (time.perf_counter() - start), n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shards", type=int, default=4, help="shards to write (default 4)")
    ap.add_argument("--frames", type=int, default=2000, help="frames at home in each shard")
    ap.add_argument("--unique", type=int, default=300, help="distinct rendered frames, cycled")
    ap.add_argument("--size", default="342x256",
                    help="frame size WIDTHxHEIGHT in pixels (default 342x256: 256 px short side)")
    ap.add_argument("--offset", type=int, default=3, help="pair offset in frames (default 3)")
    ap.add_argument("--repeats", type=int, default=2, help="runs of each measurement; the best counts")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    warnings.filterwarnings("ignore", message="The given NumPy array is not writable")  # PIL's arrays
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    size = parse_size(args.size)
    with tempfile.TemporaryDirectory(prefix="playful-loader-") as tmp:
        jpegs = render_jpegs(args.unique, size)
        urls = write_shards(Path(tmp), jpegs, shards=args.shards, frames_per_shard=args.frames, offset=args.offset)
        in_shards = shard_jpegs(urls)  # also warms the page cache for everyone below
        mb = sum(Path(u).stat().st_size for u in urls) / 1e6
        kb = np.mean([len(j) for j in in_shards]) / 1e3
        print(f"{len(urls)} shards, {len(in_shards)} JPEGs ({args.size}, mean {kb:.1f} KB), {mb:.0f} MB, one thread")
        decoder, naive_label = naive_decoder()
        r = args.repeats
        decode = best_of(r, decode_rate, in_shards)
        ours, n_ours = best_of(r, throughput, pairs(urls, offset=args.offset, shuffle=1000, seed=0))
        naive, n_naive = best_of(r, throughput, naive_pipeline(urls, decoder))
        single, n_frames = best_of(r, throughput, frames(urls, shuffle=1000, seed=0))
    assert n_ours == n_naive, (n_ours, n_naive)
    ratios = {"pairs_vs_half_decode": ours / (decode / 2), "pairs_vs_naive": ours / naive,
              "frames_vs_decode": single / decode}
    print(f"OpenCV imdecode only:         {decode:8.1f} frames/s  (baseline)")
    print(f"pairs (ours, shuffle 1000):   {ours:8.1f} pairs/s   ({n_ours} pairs; "
          f"{ratios['pairs_vs_half_decode']:.2f}x decode/2, target >= 0.8)")
    print(f"{naive_label}  {naive:8.1f} pairs/s   (ours {ratios['pairs_vs_naive']:.2f}x it, target >= 1.5)")
    print(f"frames (ours, shuffle 1000):  {single:8.1f} frames/s  ({n_frames} frames; "
          f"{ratios['frames_vs_decode']:.2f}x decode)")
    written = write_benchmark()  # prints its own line
    ratios["write_vs_tarfile"] = written["ratio"]
    ratios["write_vs_tarfile_sha256"] = written["ratio_vs_tarfile_sha256"]
    print(json.dumps({k: round(v, 3) for k, v in ratios.items()}))


if __name__ == "__main__":
    main()
