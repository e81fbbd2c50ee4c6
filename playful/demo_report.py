"""The demo's report: report.md with the Table-1-shaped results, arrows.png and curves.png."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from playful.demo_config import TEST_ENV, DemoConfig, DemoResult
from playful.formatting import fixed
from playful.train.report import action_arrows, learning_curves, results_table, write_png

ARROW_FRAMES = 8


def write_report(config: DemoConfig, out: Path, runs: dict[str, dict[str, Path]], result: DemoResult) -> Path:
    """Write the three files into ``out``; returns the path of report.md."""
    methods = list(config.methods)
    write_png(out / "arrows.png", _arrows(out, runs, methods))
    write_png(out / "curves.png", _curves(runs, methods))
    path = out / "report.md"
    path.write_text(_markdown(config, result, methods))
    return path


def _arrows(out: Path, runs: dict[str, dict[str, Path]], methods: list[str]) -> np.ndarray:
    """Test frames with true (green) and predicted (red) arrows of the best pretrained method (else BC)."""
    from playful.train.evaluation import predict_samples

    shown = next((m for m in methods if m != "BC"), "BC")
    picked = predict_samples(runs[shown]["bc"], out / "shards" / "push", "test", limit=ARROW_FRAMES * 6)
    every = slice(None, None, 6)  # spread over more than one demonstration
    pred, true = picked["predicted"][every], picked["true"][every]
    labels = [f"{shown} sq.err {float((p - t).square().mean()):.3f}" for p, t in zip(pred, true)]
    return action_arrows(picked["images"][every], pred, true, labels=labels, columns=4)


def _curves(runs: dict[str, dict[str, Path]], methods: list[str]) -> np.ndarray:
    """BC training MSE per method above, pretraining loss per method below."""
    bc = {f"BC train MSE ({m})": _series(runs[m]["bc"], "mse") for m in methods}
    pre = {f"{m} pretraining loss": _series(runs[m]["pretrain"], "loss") for m in methods if "pretrain" in runs[m]}
    top = learning_curves(bc, title="behaviour cloning on push demonstrations (train split)")
    if not pre:
        return top
    return np.concatenate([top, learning_curves(pre, title="pretraining on play", log_y=False)])


def _series(run: Path, key: str) -> list[tuple[int, float]]:
    from playful.train.run_dir import read_metrics  # here, not above: it imports torch

    return [(r["step"], r[key]) for r in read_metrics(run) if key in r]


def _markdown(config: DemoConfig, result: DemoResult, methods: list[str]) -> str:
    ev = result.evals
    lines = ["# play demo", "",
             "Held-out test MSE of the predicted push actions in an environment seen in no play recording and no "
             f"training demonstration ({TEST_ENV}), in the shards' normalised action space (lower is better). "
             "The shape of the paper's Table 1; the numbers are this run's, untuned.", "",
             results_table(result.table, methods=methods), "",
             f"For scale: always predicting the mean training action scores {_mean_action_mse(config.out):.4f}.", "",
             _verdict(result.table["push"]), "",
             "| method | test samples | MSE | mean cosine | mean angle error (deg) |",
             "| --- | ---: | ---: | ---: | ---: |"]
    for m in methods:
        e = ev[m]
        lines.append(f"| {m} | {e['samples']} | {e['mse']:.4f} | {fixed(e['cosine'])} | {fixed(e['angle_deg'], 1)} |")
    lines += ["", "Per test recording (MSE):", "", "| recording | " + " | ".join(methods) + " |",
              "| --- | " + " | ".join("---:" for _ in methods) + " |"]
    names = [r["recording"] for r in ev[methods[0]]["recordings"]]
    for i, name in enumerate(names):
        lines.append(f"| {name} | " + " | ".join(f"{ev[m]['recordings'][i]['mse']:.4f}" for m in methods) + " |")
    lines += ["", "## Setup", "",
              f"- play: {config.play_recordings} recordings x {config.play_seconds:g} s at 10 fps; push: "
              f"{config.push_demos} training demonstrations, {config.test_demos} test demonstrations",
              f"- {config.image_size} px crops, batch {config.batch_size}, {config.pretrain_steps} pretraining steps, "
              f"{config.bc_steps} BC steps, seed {config.seed}",
              "- stage times (s): " + ", ".join(f"{k} {v:.0f}" for k, v in result.stage_seconds.items()),
              f"- total {sum(result.stage_seconds.values()):.0f} s", "",
              "![predicted (red) and true (green) actions on test frames](arrows.png)", "",
              "![learning curves](curves.png)", ""]
    return "\n".join(lines)


def _verdict(row: dict[str, float]) -> str:
    """Whether PLAY beat BC in this run, and why one seed at the demo's size cannot settle the paper's claim."""
    caveat = ("One seed on a world this small cannot test the paper's claim either way: `play experiment` runs "
              "every arm over several seeds, in the paper's regime, and reports confidence intervals and verdicts.")
    if "PLAY" not in row:
        return caveat
    outcome = "beat" if row["PLAY"] < row["BC"] else "did not beat"
    return f"In this run PLAY ({row['PLAY']:.4f}) {outcome} BC from scratch ({row['BC']:.4f}). {caveat}"


def _mean_action_mse(out: Path) -> float:
    """Test MSE of a constant prediction, the train split's mean action (from index.parquet)."""
    import pyarrow.parquet as pq

    rows = pq.read_table(Path(out) / "shards" / "push" / "index.parquet",
                         columns=["split", "action", "action_valid", "is_context"]).to_pylist()
    home = [r for r in rows if r["action_valid"] and not r["is_context"]]
    train = np.array([r["action"] for r in home if r["split"] == "train"], dtype=np.float64)
    test = np.array([r["action"] for r in home if r["split"] == "test"], dtype=np.float64)
    return float(np.square(test - train.mean(axis=0)).mean())

