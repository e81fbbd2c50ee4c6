"""Synth throughput: frames/s rendered and encoded, against encode-only in the same run.

    python benchmarks/synth.py                 # quick: 320x240 play, both workers
    python benchmarks/synth.py --demo-set      # also time the set `play demo` needs

Prints frames/s of the full synth path (scene, motion, IMU, render, H.264, gpmd),
of rendering alone and of encoding alone, and the ratios. The targets are
>= 60 frames/s at 320x240 on 2 cores, and the demo set (10 min of play at 10 fps
plus 150 push demonstrations) in under 180 s.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import av
import numpy as np

from playful.synth import SynthConfig, synth
from playful.synth.environments import make_scene
from playful.synth.motion import make_episode
from playful.synth.config import parse_size
from playful.synth.recording import add_video_stream, intrinsics_for, recording_rngs
from playful.synth.render import Renderer
from playful.synth.scene import FrameState


def render_only(config: SynthConfig, frames: int) -> tuple[float, list[np.ndarray]]:
    scene_rng, motion_rng = recording_rngs(config.seed, 1)
    scene = make_scene(config.env[0], config.kind, scene_rng)
    episode = make_episode(scene, config.kind, seconds=frames / config.fps, fps=config.fps, rng=motion_rng)
    renderer = Renderer(scene, intrinsics_for(config))
    images = []
    start = time.perf_counter()
    for i in range(len(episode.times)):
        images.append(renderer.render(FrameState(episode.T_wc[i], episode.object_poses[i], float(episode.gripper[i]))))
    return len(images) / (time.perf_counter() - start), images


def encode_only(images: list[np.ndarray], path: Path, config: SynthConfig) -> float:
    """The baseline: the same frames through the same encoder settings (synth's own stream), nothing else."""
    start = time.perf_counter()
    with av.open(str(path), "w") as out:
        s = add_video_stream(out, config)
        for img in images:
            out.mux(s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")))
        out.mux(s.encode(None))
    return len(images) / (time.perf_counter() - start)


def full_synth(out: Path, **kwargs) -> tuple[float, float, int]:
    config = SynthConfig(out=out, **kwargs)
    summary = synth(config)
    return summary.frames_per_second, summary.seconds, summary.frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demo-set", action="store_true", help="also generate and time the demo's data set")
    ap.add_argument("--size", default="320x240", help="frame size WIDTHxHEIGHT in pixels (default 320x240)")
    args = ap.parse_args()
    w, h = parse_size(args.size)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = SynthConfig(out=tmp / "r", size=(w, h), env=("kitchen",))
        render_fps, images = render_only(base, 200)
        encode_fps = encode_only(images, tmp / "enc.mp4", base)
        print(f"render only, 1 core, {w}x{h}:   {render_fps:8.1f} frames/s")
        print(f"encode only, 1 core, {w}x{h}:   {encode_fps:8.1f} frames/s  (baseline)")
        fps1, _, _ = full_synth(tmp / "one", size=(w, h), recordings=2, seconds=30, workers=1)
        fps2, _, _ = full_synth(tmp / "two", size=(w, h), recordings=4, seconds=30, workers=2)
        print(f"full synth, 1 worker:          {fps1:8.1f} frames/s  ({fps1 / encode_fps:.2f}x encode-only)")
        print(f"full synth, 2 workers:         {fps2:8.1f} frames/s  ({fps2 / encode_fps:.2f}x encode-only, "
              f"{fps2 / fps1:.2f}x one worker, {fps2 / 60:.2f}x the 60 frames/s target)")
        if args.demo_set:
            _, play_s, play_n = full_synth(tmp / "demo-play", recordings=20, seconds=30, workers=2)
            _, push_s, push_n = full_synth(tmp / "demo-push", kind="push", recordings=150, seconds=8, workers=2)
            total = play_s + push_s
            print(f"demo set: {play_n} play + {push_n} push frames in {total:.1f} s "
                  f"({total / 180:.2f}x the 180 s budget)")


if __name__ == "__main__":
    main()
