"""The configuration records of ``play train`` and ``play eval``, checked before any work starts."""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path

from playful.shards.format import SPLITS

DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("auto", "fp32", "bf16")
ACTION_SPACES = ("stored", "manifest")


def available_cores() -> int:
    """Cores this process may run on (the affinity mask where the OS has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


@dataclass(frozen=True)
class TrainConfig:
    """Options of ``play train``; the CLI flags have the same names.

    ``steps`` None takes the objective's default (4,500 for pretraining, the paper's
    figure, and 1,000 for BC, its "around 1,000 gradient steps"). ``init`` is where
    every objective's convs start: ``scratch``, ``imagenet:PATH`` (a torchvision AlexNet
    state dict), a pretraining run directory or its ``encoder.pt`` (its ``layers`` convs),
    or a BC run directory or its ``policy.pt`` (the convs, not the head). ``action_space``:
    ``stored`` trains on the shards' actions as written (the catalog's normalisation,
    run-max by default), ``manifest`` standardises them with the manifest's train mean
    and std. ``val_every`` N > 0 (BC only) logs ``val_mse`` on the ``val`` split every N
    steps and at the last one.
    """

    shards: Path = Path("shards")
    objective: str = "temporal-byol"
    out: Path | None = None  # None: runs/<objective>
    steps: int | None = None
    batch_size: int = 64
    lr: float = 3e-4
    weight_decay: float = 0.0
    warmup_steps: int | None = None  # None: 5% of steps, at most 200
    image_size: int = 224
    layers: int = 3
    init: str = "scratch"
    action_space: str = "stored"
    direction_weight: float = 0.1
    ema_base: float = 0.996
    split: str = "train"
    shuffle: int = 1000
    workers: int = -1  # DataLoader processes; -1: by device (worker_count)
    device: str = "auto"
    precision: str = "auto"
    compile: bool = False
    seed: int = 0
    checkpoint_every: int = 500
    log_every: int = 10
    val_every: int = 0  # 0: no validation
    resume: bool = False
    overwrite: bool = False

    def __post_init__(self) -> None:
        from playful.train.objectives import get_objective

        object.__setattr__(self, "shards", Path(self.shards))
        objective = get_objective(self.objective)  # ValueError listing the valid names
        if self.out is None:
            object.__setattr__(self, "out", Path("runs") / self.objective)
        object.__setattr__(self, "out", Path(self.out))
        if self.steps is None:
            object.__setattr__(self, "steps", objective.default_steps)
        self._check_numbers()
        self._check_choices()

    def _check_numbers(self) -> None:
        checks = [("steps", self.steps >= 1, ">= 1"), ("batch-size", self.batch_size >= 2, ">= 2 (BatchNorm)"),
                  ("lr", self.lr > 0, "> 0"), ("weight-decay", self.weight_decay >= 0, ">= 0"),
                  ("image-size", 64 <= self.image_size <= 1024, "in 64..1024 pixels"),
                  ("layers", 1 <= self.layers <= 5, "in 1..5 AlexNet convs"),
                  ("direction-weight", self.direction_weight >= 0, ">= 0"),
                  ("ema-base", 0 <= self.ema_base < 1, "in [0, 1)"),
                  ("shuffle", self.shuffle >= 0, ">= 0"), ("workers", self.workers >= -1, ">= 0, or -1 for auto"),
                  ("checkpoint-every", self.checkpoint_every >= 1, ">= 1"), ("log-every", self.log_every >= 1, ">= 1"),
                  ("val-every", self.val_every >= 0, ">= 0 (0: off)")]
        if self.warmup_steps is not None:
            checks.append(("warmup-steps", 0 <= self.warmup_steps < self.steps, f"in 0..{self.steps - 1}"))
        for name, ok, rule in checks:
            if not ok:
                raise ValueError(f"--{name} {getattr(self, name.replace('-', '_'))!r} is not valid: must be {rule}")

    def _check_choices(self) -> None:
        for name, value, valid in (("device", self.device, DEVICES), ("precision", self.precision, PRECISIONS),
                                   ("action-space", self.action_space, ACTION_SPACES), ("split", self.split, SPLITS)):
            if value not in valid:
                raise ValueError(f"--{name} {value!r} is not valid; choose one of {', '.join(valid)}")
        if self.val_every and self.objective != "bc":
            raise ValueError(f"--val-every {self.val_every} applies to --objective bc (the validation MSE of its "
                             f"actions); pass --val-every 0 for {self.objective}")
        if self.init.startswith("imagenet:") and not self.init.removeprefix("imagenet:"):
            raise ValueError("--init imagenet:PATH needs the path of a torchvision AlexNet state dict")

    @property
    def warmup(self) -> int:
        return self.warmup_steps if self.warmup_steps is not None else min(200, self.steps // 20)

    def worker_count(self, device_type: str) -> int:
        """DataLoader workers: ``workers``, or for -1 what suits the device.

        On CUDA the cores only decode: min(4, cores - 1). On the CPU the cores also
        compute, and a step costs far more than decoding its batch (about 20 ms of a
        400 ms BYOL step at 112 px), so decoding stays in the training process on up to
        2 cores (measured on 2 cores: 140 pairs/s, against 86 with a worker beside one
        compute thread) and gets one worker beyond that.
        """
        if self.workers >= 0:
            return self.workers
        cores = available_cores()
        if device_type == "cuda":
            return max(0, min(4, cores - 1))
        return 0 if cores <= 2 else 1

    def to_json_dict(self) -> dict:
        d = asdict(self)
        d["shards"], d["out"] = str(self.shards), str(self.out)
        return d


@dataclass(frozen=True)
class EvalConfig:
    """Options of ``play eval``: a BC run (or its policy.pt) against one split of a shard set."""

    run: Path
    shards: Path = Path("shards")
    split: str = "test"
    batch_size: int = 128
    device: str = "auto"

    def __post_init__(self) -> None:
        object.__setattr__(self, "run", Path(self.run))
        object.__setattr__(self, "shards", Path(self.shards))
        if self.split not in SPLITS:
            raise ValueError(f"--split {self.split!r} is not valid; choose one of {', '.join(SPLITS)}")
        if self.device not in DEVICES:
            raise ValueError(f"--device {self.device!r} is not valid; choose one of {', '.join(DEVICES)}")
        if self.batch_size < 1:
            raise ValueError(f"--batch-size must be at least 1, got {self.batch_size}")
