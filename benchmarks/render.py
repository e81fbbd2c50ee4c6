"""Renderer throughput on one core: frames/s of ``Renderer.render`` along real play episodes.

    python benchmarks/render.py                    # 320x240 and 640x480, play, six environments
    python benchmarks/render.py --size 320x240 --kind push --envs kitchen,lab --fisheye

Threads are pinned to one (OpenCV and BLAS), as in a synth worker. Each
environment's episode is rendered ``--repeats`` times and the fastest pass
counts, so that other load on the machine disturbs the figure less. The issue's
target is >= 150 frames/s at 320x240 for a play scene.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import time

import cv2
import numpy as np

from playful.synth.environments import ENVIRONMENTS, make_scene
from playful.synth.motion import make_episode
from playful.synth.render import Renderer
from playful.synth.scene import FrameState, Intrinsics


def intrinsics(size: tuple[int, int], fisheye: bool) -> Intrinsics:
    w, h = size
    if fisheye:
        f = (w / 2) / np.radians(60)
        return Intrinsics(w, h, f, f, (w - 1) / 2, (h - 1) / 2, "fisheye", (0.05, -0.01, 0.002, 0.0))
    return Intrinsics.from_fov(w, h, 90.0)


def bench(env: str, kind: str, size, fisheye: bool, seconds: float, repeats: int) -> tuple[float, float]:
    """(best frames/s, renderer set-up seconds) for one environment."""
    scene = make_scene(env, kind, np.random.default_rng(0))
    ep = make_episode(scene, kind, seconds=seconds, fps=10, rng=np.random.default_rng(1))
    start = time.perf_counter()
    renderer = Renderer(scene, intrinsics(size, fisheye))
    setup = time.perf_counter() - start
    states = [FrameState(ep.T_wc[i], ep.object_poses[i], float(ep.gripper[i])) for i in range(len(ep.times))]
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        for s in states:
            renderer.render(s)
        best = max(best, len(states) / (time.perf_counter() - start))
    return best, setup


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", default="320x240,640x480", help="comma-separated WxH")
    p.add_argument("--kind", default="play")
    p.add_argument("--envs", default=",".join(list(ENVIRONMENTS)[:6]))
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--fisheye", action="store_true")
    args = p.parse_args()
    cv2.setNumThreads(1)
    for text in args.size.split(","):
        size = tuple(int(v) for v in text.lower().split("x"))
        rates = []
        for env in args.envs.split(","):
            fps, setup = bench(env, args.kind, size, args.fisheye, args.seconds, args.repeats)
            rates.append(fps)
            print(f"{text} {args.kind:5s} {env:10s} {fps:7.1f} frames/s  (renderer set-up {setup:.2f} s)")
        # Harmonic mean: the rate of rendering all the episodes back to back.
        print(f"{text} {args.kind} all: {len(rates) / sum(1 / r for r in rates):.1f} frames/s, one core")


if __name__ == "__main__":
    main()
