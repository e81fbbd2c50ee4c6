"""``experiment(config)``: data, then every planned run (skipping finished ones, resuming killed ones), then the report.

A run that raises is recorded with its error and left out of every average; the runs
that start from it are marked blocked; everything else goes on. A re-run retries
what failed and skips what finished, so after a SIGKILL the same command finishes
the experiment with the same numbers.
"""

from __future__ import annotations

import logging
import time
import traceback
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

from playful.experiment.arms import ARMS, arms_for
from playful.experiment.benchmark import prepare_data
from playful.experiment.config import ExperimentConfig
from playful.experiment.plan import Plan, RunSpec, make_plan
from playful.atomic import write_json_atomic
from playful.train.checkpoint import CHECKPOINT, ENCODER, POLICY

log = logging.getLogger(__name__)

__all__ = ["Event", "ExperimentResult", "RunOutcome", "experiment"]

CONFIG_FILE = "experiment.json"


@dataclass(frozen=True)
class Event:
    """Told to ``on_event``: a data stage starting, a run starting or ending, or a training step."""

    kind: str  # "stage", "run", "done", "step"
    text: str
    index: int = 0  # the run's position in the plan
    total: int = 0
    step: object = None  # playful.train.loop.StepInfo for "step"


@dataclass(frozen=True)
class RunOutcome:
    key: str
    status: str  # "trained", "finished before" (skipped), "failed", "blocked"
    seconds: float = 0.0
    error: str | None = None


@dataclass
class ExperimentResult:
    out: Path
    report: Path
    results: dict = field(repr=False)


def experiment(config: ExperimentConfig, on_event: Callable[[Event], None] | None = None) -> ExperimentResult:
    """Run ``config`` into ``config.out`` and write ``report.md``, ``results.json`` and the figures there."""
    tell = on_event or (lambda e: None)
    start = time.time()
    out = config.out
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / CONFIG_FILE, {"config": config.to_json_dict(), "started": start})
    arms = arms_for(config.arms, config.ablations)
    data = prepare_data(config, out / "data", _shard_sets_needed(config, arms),
                        lambda s: tell(Event("stage", s)))
    imagenet_problem = check_imagenet(config.imagenet)
    plan = make_plan(config, arms, data.shards, imagenet_problem)
    outcomes = execute(plan, tell)
    from playful.experiment.report import write_report

    tell(Event("stage", "evaluate and report"))
    results = write_report(config, data, plan, outcomes, seconds=time.time() - start)
    return ExperimentResult(out, out / "report.md", results)


def _shard_sets_needed(config: ExperimentConfig, arms: tuple[str, ...]) -> set[str]:
    sets = {ARMS[a].play_set for a in arms if ARMS[a].pretrain is not None}
    return sets | {ARMS[a].task_set(t) for a in arms for t in config.tasks} | set(config.tasks)


def check_imagenet(path: Path | None) -> str | None:
    """None when the file loads into AlexNet's convs, else the n/a reason that names the file."""
    if path is None:
        return None
    from playful.train.encoder import alexnet_features, copy_convs, load_state_file

    try:
        state = load_state_file(path, "--imagenet")
        copy_convs(alexnet_features(5), state.get("state_dict", state), 5, source=str(path))
    except ValueError as err:
        return f"n/a: {err}"
    return None


def weights_file(spec: RunSpec) -> Path:
    return spec.config.out / (POLICY if spec.config.objective == "bc" else ENCODER)


def execute(plan: Plan, tell: Callable[[Event], None]) -> dict[str, RunOutcome]:
    """Train every run of ``plan`` in order; a run whose needs failed is blocked, not tried."""
    outcomes: dict[str, RunOutcome] = {}
    total = len(plan.runs)
    for index, spec in enumerate(plan.runs.values()):
        broken = [k for k in spec.needs if outcomes[k].status in ("failed", "blocked")]
        if broken:
            outcomes[spec.key] = RunOutcome(spec.key, "blocked", error=f"starts from {broken[0]}, which failed")
            continue
        tell(Event("run", spec.key, index, total))
        outcomes[spec.key] = run_one(spec, lambda info, i=index: tell(Event("step", spec.key, i, total, info)))
        tell(Event("done", f"{spec.key}: {outcomes[spec.key].status}", index + 1, total))
    return outcomes


def run_one(spec: RunSpec, on_step) -> RunOutcome:
    """Train one run to its end: skipped when its weights exist, resumed from a checkpoint, else from step 0."""
    from playful.train import train

    if weights_file(spec).exists():
        return RunOutcome(spec.key, "finished before")
    error_file = spec.config.out / "error.json"
    resume = (spec.config.out / CHECKPOINT).exists()
    start = time.perf_counter()
    try:
        train(replace(spec.config, resume=resume, overwrite=not resume), on_step=on_step)
    except Exception as err:  # a crashed run is reported, not averaged in; the others go on
        message = f"{type(err).__name__}: {err}"
        log.error("run %s failed: %s", spec.key, message)
        spec.config.out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(error_file, {"error": message, "traceback": traceback.format_exc()})
        return RunOutcome(spec.key, "failed", time.perf_counter() - start, message)
    error_file.unlink(missing_ok=True)
    return RunOutcome(spec.key, "trained", time.perf_counter() - start)

