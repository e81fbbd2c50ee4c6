"""From (arm, task, seed) to the training runs it needs, each in a folder named by its configuration's hash.

A pretrained encoder is one run shared by every BC run that starts from it (both
tasks); BC-OTHER starts from the other task's BC run of the same seed. The hash
covers every option that changes the weights, with paths relative to the
experiment folder, so the same experiment finds its finished runs again and a
changed option never reuses a stale one.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from pathlib import Path

from playful.experiment.arms import ARMS, Arm
from playful.experiment.config import ExperimentConfig
from playful.train import TrainConfig

__all__ = ["ArmRun", "Plan", "RunSpec", "make_plan"]

# TrainConfig fields that do not change what a run computes.
_VOLATILE = ("out", "resume", "overwrite", "workers", "device", "log_every", "checkpoint_every", "compile")


@dataclass(frozen=True)
class RunSpec:
    """One training run: its TrainConfig and the runs it starts from."""

    key: str  # the folder name: <label>-<hash>
    config: TrainConfig
    needs: tuple[str, ...] = ()  # keys of the runs whose weights it loads


@dataclass(frozen=True)
class ArmRun:
    """What one (arm, task, seed) cell needs: its BC run, and why it cannot run if it cannot."""

    arm: str
    task: str
    seed: int
    bc: str | None  # RunSpec key; None when n/a
    pretrain: str | None = None
    unavailable: str | None = None  # the reason the cell is n/a


@dataclass
class Plan:
    runs: dict[str, RunSpec] = field(default_factory=dict)  # in an order where needs come first
    cells: list[ArmRun] = field(default_factory=list)


def run_hash(config: TrainConfig, root: Path) -> str:
    d = config.to_json_dict()
    for name in _VOLATILE:
        d.pop(name, None)
    for name in ("shards", "init"):
        d[name] = _relative(d[name], root)
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]


def _relative(value: str, root: Path) -> str:
    prefix = "imagenet:" if value.startswith("imagenet:") else ""
    path = Path(value.removeprefix(prefix))
    try:
        return prefix + str(path.resolve().relative_to(root.resolve()))
    except ValueError:
        return value  # outside the experiment (the user's ImageNet file): kept as given


class _Planner:
    def __init__(self, config: ExperimentConfig, shard_sets: dict[str, Path]):
        self.config, self.sets, self.plan = config, shard_sets, Plan()
        self.root, self.budget = config.out, config.budget

    def add(self, label: str, needs: tuple[str, ...] = (), **options) -> str:
        b = self.budget
        train = TrainConfig(out=Path("unset"), image_size=b.image_size, batch_size=b.batch_size,
                            checkpoint_every=b.checkpoint_every, device=self.config.device,
                            workers=self.config.workers, log_every=max(1, min(10, b.bc_steps // 10)), **options)
        key = f"{label}-{run_hash(train, self.root)}"
        if key not in self.plan.runs:
            self.plan.runs[key] = RunSpec(key, replace(train, out=self.root / "runs" / key), needs)
        return key

    def imagenet_init(self) -> str:
        return f"imagenet:{self.config.imagenet}"

    def pretrain(self, arm: Arm, seed: int) -> str:
        init = self.imagenet_init() if arm.imagenet else "scratch"
        label = f"{arm.pretrain}-l{arm.layers}-f{arm.play_percent}{'-i' if arm.imagenet else ''}-s{seed}"
        return self.add(label, shards=self.sets[arm.play_set], objective=arm.pretrain,
                        steps=self.budget.pretrain_steps, layers=arm.layers, init=init, seed=seed)

    def bc(self, arm: Arm, task: str, seed: int, init: str, needs: tuple[str, ...]) -> str:
        label = f"bc-{arm.name.lower()}-{task}-s{seed}"
        return self.add(label, needs, shards=self.sets[arm.task_set(task)], objective="bc",
                        steps=self.budget.bc_steps, layers=arm.layers, init=init, seed=seed,
                        val_every=self.budget.val_every)

    def scratch_bc(self, task: str, seed: int) -> str:
        return self.bc(ARMS["BC"], task, seed, "scratch", ())

    def cell(self, arm: Arm, task: str, seed: int) -> ArmRun:
        missing = self.missing(arm, task)
        if missing:
            return ArmRun(arm.name, task, seed, None, unavailable=missing)
        if arm.pretrain is not None:
            pre = self.pretrain(arm, seed)
            return ArmRun(arm.name, task, seed, self.bc(arm, task, seed, str(self.root / "runs" / pre), (pre,)), pre)
        if arm.other_task:
            other = self.scratch_bc(next(t for t in self.config.tasks if t != task), seed)
            return ArmRun(arm.name, task, seed, self.bc(arm, task, seed, str(self.root / "runs" / other), (other,)))
        init = self.imagenet_init() if arm.imagenet else "scratch"
        return ArmRun(arm.name, task, seed, self.bc(arm, task, seed, init, ()))

    def missing(self, arm: Arm, task: str) -> str | None:
        if arm.imagenet and self.config.imagenet is None:
            return "n/a: no ImageNet weights given (--imagenet PATH, a torchvision AlexNet state dict)"
        if arm.task_set(task) not in self.sets:
            return f"n/a: no {arm.task_set(task)} shard set (no {task} demonstrations{' twice over' * (arm.demos > 1)})"
        if arm.pretrain is not None and arm.play_set not in self.sets:
            return f"n/a: no {arm.play_set} shard set (no play data)"
        if arm.other_task and (len(self.config.tasks) < 2 or any(t not in self.sets for t in self.config.tasks)):
            return "n/a: BC-OTHER needs the demonstrations of both tasks"
        return None


def make_plan(config: ExperimentConfig, arms: tuple[str, ...], shard_sets: dict[str, Path],
              unusable_imagenet: str | None = None) -> Plan:
    """Every run of every (arm, task, seed), needs first; ``unusable_imagenet`` marks the -I arms n/a."""
    planner = _Planner(config, shard_sets)
    for seed in range(config.seeds):
        for task in config.tasks:
            for name in arms:
                arm = ARMS[name]
                if arm.imagenet and unusable_imagenet:
                    planner.plan.cells.append(ArmRun(name, task, seed, None, unavailable=unusable_imagenet))
                else:
                    planner.plan.cells.append(planner.cell(arm, task, seed))
    runs = planner.plan.runs
    planner.plan.runs = dict(sorted(runs.items(), key=lambda kv: len(kv[1].needs)))  # pretrains and scratch first
    return planner.plan
