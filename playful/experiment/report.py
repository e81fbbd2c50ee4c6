"""The experiment's results: every number in ``results.json``, the readable version in ``report.md``, figures as PNG.

Nothing here is written by hand: the table's means and intervals, the paired
differences against BC and the verdicts are computed from the scored runs
(``scores.py``, ``stats.py``, ``claims.py``), and the headroom and diagnostics from
the data and the weights (``diagnostics.py``).
"""

from __future__ import annotations

import json
import logging
import platform
import subprocess
from dataclasses import asdict
from pathlib import Path

from playful.experiment import diagnostics, figures
from playful.experiment.arms import ARMS, FRACTIONS
from playful.experiment.claims import compare, evaluate_claims
from playful.experiment.markdown import render
from playful.experiment.scores import arm_results, score_cells
from playful.experiment.stats import mean_ci
from playful.atomic import write_json_atomic
from playful.train.report import write_png
from playful.train.run_dir import read_metrics

log = logging.getLogger(__name__)

__all__ = ["write_report"]


def write_report(config, data, plan, outcomes, *, seconds: float) -> dict:
    """Score, summarise and write report.md, results.json and the PNGs into ``config.out``; returns the results."""
    scores = score_cells(plan, outcomes, data.shards)
    arms = arm_results(scores)
    results = {
        "experiment": _provenance(config, seconds),
        "data": _data_summary(data),
        "runs": {k: {**asdict(o), "objective": plan.runs[k].config.objective} for k, o in outcomes.items()},
        "cells": [s.to_json_dict() for s in scores],
        "table": _table(config, scores),
        "table_val": _table(config, scores, "val_mse"),
        "against_bc": _against_bc(arms),
        "claims": [c.to_json_dict() for c in evaluate_claims(arms)],
        "headroom": _headroom(config, data, scores),
    }
    results["experiment"]["train_hours"] = round(sum(
        rows[-1].get("seconds", 0.0) for rows in (read_metrics(plan.runs[k].config.out) for k, o in outcomes.items()
                                                  if o.status in ("trained", "finished before")) if rows) / 3600, 3)
    results["diagnostics"] = _diagnostics(config, data, plan, outcomes, scores)
    results["figures"] = _figures(config, data, plan, outcomes, scores, results["table"])
    results = json.loads(json.dumps(results))  # what the API returns is what results.json holds
    write_json_atomic(config.out / "results.json", results)
    partial = config.out / "report.md.partial"
    partial.write_text(render(results))
    partial.replace(config.out / "report.md")
    return results


def _git_revision() -> str:
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown (git not available)"
    if rev.returncode != 0:
        return "unknown (not a git checkout)"
    return rev.stdout.strip() + (" with uncommitted changes" if dirty.stdout.strip() else "")


def _provenance(config, seconds: float) -> dict:
    import torch

    from playful.train.config import available_cores
    from playful.train.device import pick_device

    device = pick_device(config.device)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU ({available_cores()} cores)"
    return {"command": config.command or "(Python API)", "config": config.to_json_dict(), "git": _git_revision(),
            "machine": f"{platform.node()} {platform.machine()} {platform.system()} {platform.release()}",
            "python": platform.python_version(), "torch": torch.__version__, "device": name,
            "hours": round(seconds / 3600, 3)}


def _data_summary(data) -> dict:
    from playful.experiment.benchmark import split_envs
    from playful.shards.format import INDEX_FILE

    import pyarrow.parquet as pq

    sets = {}
    for name, folder in data.shards.items():
        rows = pq.read_table(folder / INDEX_FILE, columns=["split", "is_context", "recording"]).to_pylist()
        home = [r for r in rows if not r["is_context"]]
        sets[name] = {split: {"frames": sum(r["split"] == split for r in home),
                              "recordings": len({r["recording"] for r in home if r["split"] == split}),
                              "envs": sorted(envs)} for split, envs in split_envs(folder).items()}
    play = sets.get("play", {}).get("train", {}).get("frames", 0)
    ratios = {t: play / s["train"]["frames"] for t, s in sets.items()
              if not t.startswith("play") and s.get("train", {}).get("frames")}
    return {"synthetic": data.synthetic, "sets": sets, "play_to_demo_frames": ratios,
            "play_envs": len(sets.get("play", {}).get("train", {}).get("envs", []))}


def _table(config, scores, field: str = "test_mse") -> dict:
    """task -> arm -> mean ``field`` (test or val MSE) with its 95 % t-interval over the seeds that scored,
    and what did not."""
    table: dict[str, dict] = {}
    for task in config.tasks:
        for arm in dict.fromkeys(s.arm for s in scores):
            cells = [s for s in scores if s.task == task and s.arm == arm]
            ok = [getattr(s, field) for s in cells if s.status == "ok" and getattr(s, field) is not None]
            entry = {"not_scored": [{"seed": s.seed, "status": s.status, "reason": s.reason}
                                    for s in cells if s.status != "ok"]}
            if ok:
                entry.update(mean_ci(ok).to_json_dict(), seeds=len(ok))
            table.setdefault(task, {})[arm] = entry
    return table


def _against_bc(arms) -> dict:
    out: dict[str, dict] = {}
    for (task, arm), result in arms.items():
        if arm != "BC" and (task, "BC") in arms:
            try:
                out.setdefault(task, {})[arm] = compare(result, arms[(task, "BC")],
                                                        labels=(f"{task}/{arm}", f"{task}/BC")).to_json_dict()
            except ValueError as err:
                out.setdefault(task, {})[arm] = {"unavailable": str(err)}
    return out


def _headroom(config, data, scores) -> dict:
    """Per task: the oracle floor, the mean action, and BC's train and test MSE with their gap per seed."""
    out = {}
    for task in config.tasks:
        if task not in data.shards:
            continue
        bc = [s for s in scores if s.task == task and s.arm == "BC" and s.status == "ok"]
        entry = {"oracle": diagnostics.oracle_floor(data.shards[task], data.videos),
                 "mean_action": diagnostics.mean_action(data.shards[task])}
        if bc:
            entry["bc_test"] = mean_ci([s.test_mse for s in bc]).to_json_dict()
            entry["bc_train"] = mean_ci([s.train_mse for s in bc]).to_json_dict()
            entry["bc_gap"] = mean_ci([s.test_mse - s.train_mse for s in bc]).to_json_dict()
            floor, ignore = entry["oracle"].get("test_mse"), entry["mean_action"]["test_mse"]
            if floor is not None and ignore > floor:
                bc_test = entry["bc_test"]["estimate"]
                # 0: BC scores as ignoring the image does; 1: as the oracle does.
                entry["bc_share_of_headroom"] = (ignore - bc_test) / (ignore - floor)
                entry["bc_above_oracle"] = bc_test - floor
        out[task] = entry
    return out


def _seed0(plan, scores, task: str) -> dict[str, Path]:
    return {s.arm: plan.runs[s.run].config.out for s in scores
            if s.task == task and s.seed == 0 and s.status == "ok"}


def _pretrain_runs(plan, outcomes) -> dict[str, Path]:
    """Seed-0 pretraining runs that finished, by arm label (objective, layers, fraction, ImageNet start)."""
    runs = {}
    for key, spec in plan.runs.items():
        c = spec.config
        if c.objective != "bc" and c.seed == 0 and outcomes[key].status in ("trained", "finished before"):
            runs[key.rsplit("-", 2)[0]] = c.out
    return runs


def _diagnostics(config, data, plan, outcomes, scores) -> dict:
    pretrained = _pretrain_runs(plan, outcomes)
    encoders = {"random (3 convs)": ("random", 3), **{n: ("file", p / "encoder.pt") for n, p in pretrained.items()}}
    if config.imagenet is not None:
        encoders["imagenet (3 convs)"] = ("imagenet", config.imagenet)
    probes = {task: diagnostics.probes(data.shards[task], encoders, config.budget.image_size)
              for task in config.tasks if task in data.shards}
    moved = {}
    for key, spec in plan.runs.items():
        if spec.config.seed == 0 and outcomes[key].status in ("trained", "finished before"):
            try:
                moved[key] = diagnostics.run_weight_change(spec.config)
            except (ValueError, OSError, KeyError) as err:
                moved[key] = {"unavailable": str(err)}
    curves = {}
    for key, spec in plan.runs.items():
        if outcomes[key].status in ("trained", "finished before"):
            metric = "val_mse" if spec.config.objective == "bc" else "loss"
            curves[key] = {"metric": metric, **diagnostics.levelled(read_metrics(spec.config.out), metric)}
    return {"probes": probes, "weight_change": moved, "levelled": curves}


def _figures(config, data, plan, outcomes, scores, table) -> dict[str, str]:
    """Write the PNGs; name -> file (relative to the report)."""
    out, written = config.out, {}
    for task in config.tasks:
        runs = _seed0(plan, scores, task)
        if not runs:
            continue
        write_png(out / f"curves-{task}.png", figures.bc_curves(runs, task))
        written[f"curves-{task}"] = f"curves-{task}.png"
        try:
            frames = figures.arrow_frames(data.shards[task])
            write_png(out / f"arrows-{task}.png", figures.arrows_by_arm(frames, runs))
            written[f"arrows-{task}"] = f"arrows-{task}.png"
        except ValueError as err:
            log.warning("no arrows for %s: %s", task, err)
    pretrained = _pretrain_runs(plan, outcomes)
    if pretrained:
        write_png(out / "pretraining.png", figures.pretraining_curves(pretrained))
        written["pretraining"] = "pretraining.png"
    for name, xs in (("layers", {"PLAY": 3, "PLAY-L4": 4, "PLAY-L5": 5}),
                     ("fraction", {("PLAY" if p == 100 else f"PLAY-F{p}"): p for p in FRACTIONS})):
        points = {task: [(x, row[arm]["estimate"], row[arm].get("low"), row[arm].get("high"))
                         for arm, x in xs.items() if "estimate" in row.get(arm, {})] for task, row in table.items()}
        if any(len(p) > 1 for p in points.values()) and any(ARMS[a].ablation == name for a in xs):
            title = {"layers": "test MSE by convs pretrained", "fraction": "test MSE by % of play"}[name]
            write_png(out / f"ablation-{name}.png", figures.ablation_chart(points, title=title))
            written[f"ablation-{name}"] = f"ablation-{name}.png"
    return written

