"""Every (arm, task, seed) cell's BC run scored: test MSE per recording, train and validation MSE.

The test split is always the 1x task set's (the 2x set holds the same test recordings),
so every arm is scored on the same frames; ``play eval``'s ``eval-<split>.json`` in the
run folder caches a score until the policy changes.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from playful.experiment.arms import ARMS
from playful.experiment.claims import ArmResult
from playful.experiment.plan import Plan
from playful.train.checkpoint import POLICY
from playful.train.run_dir import read_metrics

log = logging.getLogger(__name__)

__all__ = ["CellScore", "arm_results", "score_cells"]


@dataclass(frozen=True)
class CellScore:
    arm: str
    task: str
    seed: int
    status: str  # "ok", "n/a", "failed", "blocked"
    reason: str | None = None
    run: str | None = None
    test_mse: float | None = None
    train_mse: float | None = None
    val_mse: float | None = None
    recordings: dict[str, dict] = field(default_factory=dict)  # name -> {"mse", "samples", "env"}

    def to_json_dict(self) -> dict:
        return asdict(self)


def _cached_eval(run: Path, shards: Path, split: str):
    """The run's EvalResult on ``split``: its ``eval-<split>.json`` when newer than the policy and of these shards."""
    from playful.train import EvalConfig, evaluate
    from playful.train.evaluation import EvalResult

    cached = run / f"eval-{split}.json"
    if cached.exists() and cached.stat().st_mtime >= (run / POLICY).stat().st_mtime:
        saved = json.loads(cached.read_text())
        if Path(saved.get("shards", "")) == shards:
            try:
                return EvalResult.from_json_dict(saved)
            except ValueError as err:
                raise ValueError(f"{cached}: {err}") from err
    return evaluate(EvalConfig(run=run, shards=shards, split=split))


def _last_val(run: Path) -> float | None:
    values = [r["val_mse"] for r in read_metrics(run) if "val_mse" in r]
    return values[-1] if values else None


def score_cell(cell, plan: Plan, outcomes: dict, shards: dict[str, Path]) -> CellScore:
    base = dict(arm=cell.arm, task=cell.task, seed=cell.seed, run=cell.bc)
    if cell.bc is None:
        return CellScore(**base, status="n/a", reason=cell.unavailable)
    outcome = outcomes[cell.bc]
    if outcome.status in ("failed", "blocked"):
        return CellScore(**base, status=outcome.status, reason=outcome.error)
    run = plan.runs[cell.bc].config.out
    try:
        test = _cached_eval(run, shards[cell.task], "test")
        train = _cached_eval(run, shards[ARMS[cell.arm].task_set(cell.task)], "train")
    except (ValueError, OSError) as err:
        return CellScore(**base, status="failed", reason=f"evaluation: {err}")
    recordings = {r.recording: {"mse": r.mse, "samples": r.samples, "env": r.env} for r in test.recordings}
    return CellScore(**base, status="ok", test_mse=test.mse, train_mse=train.mse, val_mse=_last_val(run),
                     recordings=recordings)


def score_cells(plan: Plan, outcomes: dict, shards: dict[str, Path]) -> list[CellScore]:
    return [score_cell(cell, plan, outcomes, shards) for cell in plan.cells]


def arm_results(scores: list[CellScore]) -> dict[tuple[str, str], ArmResult]:
    """(task, arm) -> the per-recording test MSE of its scored seeds, for the statistics."""
    grouped: dict[tuple[str, str], list[CellScore]] = {}
    for s in scores:
        if s.status == "ok":
            grouped.setdefault((s.task, s.arm), []).append(s)
    results = {}
    for key, cells in grouped.items():
        cells.sort(key=lambda c: c.seed)
        names = tuple(sorted(cells[0].recordings))
        mse = np.array([[c.recordings[n]["mse"] for n in names] for c in cells], dtype=np.float64)
        samples = np.array([cells[0].recordings[n]["samples"] for n in names], dtype=np.float64)
        results[key] = ArmResult(seeds=tuple(c.seed for c in cells), recordings=names, mse=mse, samples=samples)
    return results
