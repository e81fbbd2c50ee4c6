"""Pretraining step time on the CPU: our ``objectives.BYOL`` against reference BYOLs from public libraries.

Part ``reference`` (target: our step time <= 1.0x the reference's) needs torchvision and
the reference libraries, which the product must not depend on, so it runs in a separate venv:

    python3.11 -m venv /work/venv-ref
    /work/venv-ref/bin/pip install torch==2.14.1 torchvision==0.29.1
    /work/venv-ref/bin/pip install byol-pytorch lightly
    /work/venv-ref/bin/pip install -e /work/main      # after torch, so pip keeps that torch

    /work/venv-ref/bin/python benchmarks/train.py --reference byol-pytorch               # 112 px, 3 rounds x 20 steps
    /work/venv-ref/bin/python benchmarks/train.py --reference byol-pytorch lightly --image-size 112 224 --steps 10

Both sides get the same method and the same work, so what is compared is the implementation:

- the same encoder (``AlexNetEncoder(3)``: C64-C192-C384 + global average pooling, a (B, 384)
  feature), Linear-BN-ReLU-Linear projector 384-384-128 and predictor 128-384-128, fp32, CPU, the
  same ``torch.set_num_threads``, batch ``--batch`` (64) images at ``--image-size``;
- the same fixed augmentation, none: a float (B, 3, S, S) tensor already at size S is both views
  (ours: ``augment = lambda imgs: (imgs, None)`` with that tensor as ``image`` and ``partner_image``;
  byol-pytorch: ``augment_fn = augment_fn2 = identity``);
- one step = forward (online on both views, target on both views, 2 - 2cos loss both ways) +
  backward + ``Adam(lr=3e-4).step()`` over the trainable parameters (``train.loop`` uses AdamW) +
  the momentum (EMA) update (ours: ``update_target(tau)``; byol-pytorch: ``update_moving_average()``;
  lightly: ``update_momentum``);
- byol-pytorch 0.9: ``hidden_layer=-1`` (its representation is the wrapped net's output, here the
  encoder's pooled feature), ``use_simplicial_embeddings=False`` (on by default there, not BYOL);
- lightly: ``BYOLProjectionHead`` / ``BYOLPredictionHead`` + ``update_momentum`` with
  ``cosine_schedule`` and ``NegativeCosineSimilarity``, the two views concatenated into one pass per
  network like the other two (lightly's examples run each view separately).

After ``--warmup`` steps each, ``--rounds`` rounds of ``--steps`` steps per side run the sides one
step each in turn, the order turning every step, so load from other processes on a shared machine
falls on all sides alike. The table gives each side's median step time (and per round), the ratio
of medians ours / reference (the target), the median of the paired per-step ratios and the ratio
of the minimums. With 2 threads on a 2-core machine that other processes also use, a step can take
4x its idle time; ``--threads 1`` gives steadier figures there.

Part ``pipeline`` (target: the full pipeline reaches >= 0.9x the images/s of the step alone
on in-memory tensors, batch 64, 112 px) runs in the main venv:

    python benchmarks/train.py --part pipeline                  # temporal-byol, 3 rounds x 20 steps
    python benchmarks/train.py --part pipeline --objective bc

It synthesises play videos, ingests them at the default 256 px and shards them, then runs
``playful.train.loop.train`` twice per round: once as a user would (shards streamed and decoded by
DataLoader workers, batched, augmented on the device, stepped), once with ``loop.batches`` replaced
by one real batch handed out again and again, so the only difference is the data path. images/s
counts samples (pairs for temporal-byol) over the steps after ``--warmup``. The loop gives the
compute threads the cores its decoding workers leave (``device.cpu_threads``); a third figure gives
the in-memory step every core, to show what the workers' cores cost on a small CPU.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from dataclasses import dataclass
from typing import Callable

import torch
from torch import nn

SETUP = __doc__.split("\n\n")[2]  # the venv commands above
REFERENCES = ("byol-pytorch", "lightly")
TAU = 0.996  # BYOL's base EMA rate; every side uses it (the rate does not change the step's cost)


def _missing(what: str, exn: Exception) -> SystemExit:
    return SystemExit(f"{what} is not importable here ({type(exn).__name__}: {exn}).\n"
                      f"Run this part in a venv that has it:\n\n{SETUP}\n")


def trainable(module: nn.Module) -> list[nn.Parameter]:
    return [p for p in module.parameters() if p.requires_grad]


def identity(x: torch.Tensor) -> torch.Tensor:
    return x


@dataclass
class Side:
    """One BYOL implementation, built fresh: ``step(x)`` runs one full training step on images ``x``."""

    name: str
    step: Callable[[torch.Tensor], None]
    params: int  # trainable parameters, a check that the sides build the same networks


def ours(image_size: int, lr: float) -> Side:
    from playful.train.objectives import BYOL

    model = BYOL(3, temporal=True).train()
    optimizer = torch.optim.Adam(trainable(model), lr=lr)

    def augment(images: torch.Tensor):
        return images, None

    def step(x: torch.Tensor) -> None:
        loss, _ = model({"image": x, "partner_image": x}, augment)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        model.update_target(TAU)

    return Side("ours (playful BYOL)", step, sum(p.numel() for p in trainable(model)))


def byol_pytorch(image_size: int, lr: float) -> Side:
    try:
        from byol_pytorch import BYOL
    except ImportError as exn:
        raise _missing("byol-pytorch", exn) from None
    from playful.train.encoder import AlexNetEncoder

    learner = BYOL(AlexNetEncoder(3), image_size=image_size, hidden_layer=-1, projection_size=128,
                   projection_hidden_size=384, augment_fn=identity, augment_fn2=identity,
                   moving_average_decay=TAU, use_momentum=True, use_simplicial_embeddings=False).train()
    optimizer = torch.optim.Adam(trainable(learner), lr=lr)

    def step(x: torch.Tensor) -> None:
        loss = learner(x)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        learner.update_moving_average()

    return Side("byol-pytorch", step, sum(p.numel() for p in trainable(learner)))


def lightly_byol(image_size: int, lr: float) -> Side:
    try:
        from lightly.loss import NegativeCosineSimilarity
        from lightly.models.modules import BYOLPredictionHead, BYOLProjectionHead
        from lightly.models.utils import deactivate_requires_grad, update_momentum
        from lightly.utils.scheduler import cosine_schedule
    except ImportError as exn:
        raise _missing("lightly", exn) from None
    from playful.train.encoder import AlexNetEncoder

    class LightlyBYOL(nn.Module):  # lightly's BYOL example, with our encoder and sizes
        def __init__(self):
            super().__init__()
            self.backbone = AlexNetEncoder(3)
            self.projection_head = BYOLProjectionHead(384, 384, 128)
            self.prediction_head = BYOLPredictionHead(128, 384, 128)
            self.backbone_momentum = copy.deepcopy(self.backbone)
            self.projection_head_momentum = copy.deepcopy(self.projection_head)
            deactivate_requires_grad(self.backbone_momentum)
            deactivate_requires_grad(self.projection_head_momentum)

        def forward(self, x):
            return self.prediction_head(self.projection_head(self.backbone(x).flatten(start_dim=1)))

        def forward_momentum(self, x):
            return self.projection_head_momentum(self.backbone_momentum(x).flatten(start_dim=1)).detach()

    model = LightlyBYOL().train()
    criterion = NegativeCosineSimilarity()
    optimizer = torch.optim.Adam(trainable(model), lr=lr)
    count = [0]

    def step(x: torch.Tensor) -> None:
        momentum = cosine_schedule(count[0], 10_000, TAU, 1)
        count[0] += 1
        update_momentum(model.backbone, model.backbone_momentum, m=momentum)
        update_momentum(model.projection_head, model.projection_head_momentum, m=momentum)
        views = torch.cat([x, x])  # both views, one pass per network
        p0, p1 = model(views).chunk(2)
        z0, z1 = model.forward_momentum(views).chunk(2)
        loss = 0.5 * (criterion(p0, z1) + criterion(p1, z0))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    return Side("lightly", step, sum(p.numel() for p in trainable(model)))


BUILDERS = {"ours": ours, "byol-pytorch": byol_pytorch, "lightly": lightly_byol}


def library_versions(references: list[str]) -> str:
    from importlib.metadata import PackageNotFoundError, version

    out = [f"torch {torch.__version__}"]
    for name in ["torchvision", *references]:
        try:
            out.append(f"{name} {version(name)}")
        except PackageNotFoundError:
            out.append(f"{name} (not installed)")
    return ", ".join(out)


def bench_size(image_size: int, args) -> dict[str, list[float]]:
    names = ["ours", *args.reference]
    sides = {}
    for name in names:
        torch.manual_seed(0)
        sides[name] = BUILDERS[name](image_size, args.lr)
    if len({sides[n].params for n in names}) != 1:
        print("  note: trainable parameter counts differ: "
              + ", ".join(f"{sides[n].name} {sides[n].params:,}" for n in names), file=sys.stderr)
    x = torch.randn(args.batch, 3, image_size, image_size, generator=torch.Generator().manual_seed(1))
    for name in names:
        for _ in range(args.warmup):
            sides[name].step(x)
    times: dict[str, list[float]] = {n: [] for n in names}
    per_round: dict[str, list[float]] = {n: [] for n in names}
    for r in range(args.rounds):
        block: dict[str, list[float]] = {n: [] for n in names}
        for i in range(args.steps):  # one step of each side in turn, the order turning every step
            for name in names if (r + i) % 2 == 0 else names[::-1]:
                start = time.perf_counter()
                sides[name].step(x)
                block[name].append(time.perf_counter() - start)
        for name in names:
            times[name] += block[name]
            per_round[name].append(statistics.median(block[name]))
    print(f"\nimage {image_size}x{image_size}, batch {args.batch} (x2 views), {torch.get_num_threads()} threads, "
          f"{args.rounds} rounds x {args.steps} steps per side after {args.warmup} warm-up "
          f"(trainable params {sides['ours'].params:,})")
    head = (f"  {'side':<26}{'median s/step':>14}{'min':>8}  {'per-round medians':<{6 * args.rounds + 2}}"
            f"{'ours/it':>8}{'paired':>8}")
    print(head)
    print("  " + "-" * (len(head) - 2))
    ours_median = statistics.median(times["ours"])
    for name in names:
        median = statistics.median(times[name])
        ratio = paired = ""
        if name != "ours":
            ratio = f"{ours_median / median:.3f}"
            paired = f"{statistics.median(a / b for a, b in zip(times['ours'], times[name])):.3f}"
        rounds = " ".join(f"{m:.3f}" for m in per_round[name])
        print(f"  {sides[name].name:<26}{median:>14.3f}{min(times[name]):>8.3f}  {rounds:<{6 * args.rounds + 2}}"
              f"{ratio:>8}{paired:>8}")
    for name in args.reference:
        ratio = ours_median / statistics.median(times[name])
        verdict = "meets" if ratio <= 1.0 else "MISSES"
        print(f"  ours / {sides[name].name}: {ratio:.3f}x (ratio of medians) -> {verdict} the target (<= 1.0x); "
              f"ratio of minimums {min(times['ours']) / min(times[name]):.3f}x")
    return times


def reference(args) -> None:
    for name in args.reference:  # fail early, with the setup commands, before any timing
        BUILDERS[name](args.image_size[0], args.lr)
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"BYOL pretraining step on the CPU: {library_versions(args.reference)}")
    for size in args.image_size:
        bench_size(size, args)


# ---- part pipeline: streaming shards vs the same step on in-memory tensors (main venv) -----------


def make_shards(folder, recordings: int, seconds: float, size: int):
    """Synth play -> ingest (short side ``size``) -> shards, as a user would run them."""
    from playful.ingest import IngestConfig, ingest
    from playful.shards import ShardConfig, shard
    from playful.synth import SynthConfig, synth

    synth(SynthConfig(out=folder / "videos", recordings=recordings, seconds=seconds, fps=10, size=(448, 336)))
    ingest(IngestConfig(videos=folder / "videos", out=folder / "catalog", fps=10, size=size))
    shard(ShardConfig(catalog=folder / "catalog", out=folder / "shards", val=0.0))
    return folder / "shards"


def timed_run(config, *, warmup: int, in_memory: bool) -> float:
    """images/s of steps after ``warmup``, through ``loop.train``; in memory, ``loop.batches`` is replaced
    by one real batch handed out again and again, so everything but the data path is the same code."""
    from playful.train import loop

    times = []
    real = loop.batches
    if in_memory:
        def one_batch(*args, **kwargs):
            batch = next(real(*args, **kwargs))
            while True:
                yield batch
        loop.batches = one_batch
    try:
        loop.train(config, on_step=lambda info: times.append(time.perf_counter()))
    finally:
        loop.batches = real
    steps = len(times) - 1 - warmup
    return config.batch_size * steps / (times[-1] - times[warmup])


def pipeline(args) -> None:
    import dataclasses
    import os
    import tempfile
    from pathlib import Path

    from playful.train import TrainConfig

    with tempfile.TemporaryDirectory() as tmp:
        shards = make_shards(Path(tmp), args.recordings, args.seconds, args.ingest_size)
        base = TrainConfig(shards=shards, out=Path(tmp) / "run", objective=args.objective, steps=args.steps,
                           batch_size=args.batch, image_size=args.image_size[0], workers=args.workers,
                           overwrite=True, checkpoint_every=10**9, log_every=10**9)
        threads = torch.get_num_threads()
        results: dict[str, list[float]] = {"pipeline": [], "in memory": [], "in memory, all cores": []}
        for _ in range(args.rounds):
            results["pipeline"].append(timed_run(base, warmup=args.warmup, in_memory=False))
            results["in memory"].append(timed_run(base, warmup=args.warmup, in_memory=True))
            if base.worker_count("cpu"):  # the step alone may also have the cores the decoding workers had
                results["in memory, all cores"].append(
                    timed_run(dataclasses.replace(base, workers=0), warmup=args.warmup, in_memory=True))
        torch.set_num_threads(threads)
    pipe = statistics.median(results["pipeline"])
    print(f"{args.objective}, batch {args.batch}, {args.image_size[0]} px crops of {args.ingest_size} px frames, "
          f"{base.worker_count('cpu')} decoding worker(s), {os.cpu_count()} cores, {args.rounds} rounds x "
          f"{args.steps - args.warmup - 1} timed steps")
    for name, values in results.items():
        if values:
            med = statistics.median(values)
            print(f"  {name:22s} {med:8.1f} images/s   rounds: {', '.join(f'{v:.1f}' for v in values)}"
                  + ("" if name == "pipeline" else f"   pipeline / this: {pipe / med:.2f}x"))
    ratio = pipe / statistics.median(results["in memory"])
    print(f"pipeline / in-memory step (same compute threads): {ratio:.2f}x (target >= 0.9x)")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", choices=("reference", "pipeline"), default="reference")
    parser.add_argument("--reference", nargs="+", choices=REFERENCES, default=["byol-pytorch"])
    parser.add_argument("--image-size", nargs="+", type=int, default=[112])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--steps", type=int, default=20, help="timed steps per side per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--threads", type=int, default=0, help="torch.set_num_threads (0: leave torch's default)")
    parser.add_argument("--lr", type=float, default=3e-4)
    pipe = parser.add_argument_group("part pipeline")
    pipe.add_argument("--objective", default="temporal-byol", help="what the pipeline trains")
    pipe.add_argument("--workers", type=int, default=-1, help="DataLoader workers (-1: the loop's default)")
    pipe.add_argument("--recordings", type=int, default=4, help="synth play recordings for the shards")
    pipe.add_argument("--seconds", type=float, default=20.0, help="length of each, at 10 fps")
    pipe.add_argument("--ingest-size", type=int, default=256, help="short side of the stored frames")
    args = parser.parse_args(argv)
    if args.part == "pipeline":
        args.steps += args.warmup + 1  # train() runs warm-up and timed steps in one go
    {"reference": reference, "pipeline": pipeline}[args.part](args)


if __name__ == "__main__":
    main()
