"""The report's pictures: learning curves per arm, Figure 4's arrows per arm on the same test frames, ablations.

Drawn with ``playful.train.report`` (OpenCV + numpy), RGB uint8.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from playful.shards import readers
from playful.train.report import action_arrows, learning_curves
from playful.train.run_dir import read_metrics

__all__ = ["ablation_chart", "arrow_frames", "arrows_by_arm", "bc_curves", "pretraining_curves"]

ARROW_RECORDINGS = 4  # test recordings the arrows are taken from
ARROWS_PER_RECORDING = 2


def _series(run: Path, key: str) -> list[tuple[int, float]]:
    return [(r["step"], r[key]) for r in read_metrics(run) if key in r]


def bc_curves(runs: dict[str, Path], task: str) -> np.ndarray:
    """BC's training MSE (augmented batches) above, its validation MSE below, one line per arm."""
    train = {f"{arm} train": _series(run, "mse") for arm, run in runs.items()}
    val = {f"{arm} val": _series(run, "val_mse") for arm, run in runs.items()}
    return np.concatenate([learning_curves(train, title=f"BC on {task}: training MSE (seed 0)"),
                           learning_curves(val, title=f"BC on {task}: validation MSE (seed 0)")])


def pretraining_curves(runs: dict[str, Path]) -> np.ndarray:
    """One chart per objective's loss (their scales differ), side by side in rows of two."""
    charts = [learning_curves({name: _series(run, "loss")}, title=f"{name} pretraining loss (seed 0)",
                              log_y=False, size=(560, 360)) for name, run in runs.items()]
    charts += [np.full_like(charts[0], 255)] * (len(charts) % 2)
    return np.concatenate([np.concatenate(charts[i:i + 2], axis=1) for i in range(0, len(charts), 2)])


def arrow_frames(shards: Path) -> dict:
    """Test frames spread over several recordings: {"images" (N, 3, H, W) uint8, "action" (N, 3), "labels"}."""
    by_recording: dict[str, list[dict]] = {}
    for sample in readers.actions(readers.shard_urls(shards, "test"), shuffle=0, meta=True):
        by_recording.setdefault(sample["meta"]["recording_name"], []).append(sample)
    picked, labels = [], []
    for name in sorted(by_recording)[:ARROW_RECORDINGS]:
        samples = by_recording[name]
        for k in range(ARROWS_PER_RECORDING):
            i = (k + 1) * len(samples) // (ARROWS_PER_RECORDING + 1)
            picked.append(samples[i])
            labels.append(f"{name} #{samples[i]['meta']['frame_index']}")
    if not picked:
        raise ValueError(f"{shards}: the test split has no sample with a valid action")
    batch = readers.collate(picked)
    return {"images": batch["image"], "action": batch["action"], "labels": labels}


def arrows_by_arm(frames: dict, policies: dict[str, Path]) -> np.ndarray:
    """One row of arrows per arm (its seed-0 policy) on the same frames; true in green, predicted in red."""
    import torch

    from playful.train.augment import center_view
    from playful.train.evaluation import load_policy_model

    rows = []
    for arm, run in policies.items():
        model, state = load_policy_model(run)
        with torch.no_grad():
            pred = model.policy(center_view(frames["images"], int(state["image_size"]))).float()
        true = model.targets(frames["action"])
        labels = [f"{arm}: {lab} err {float((p - t).square().mean()):.3f}"
                  for lab, p, t in zip(frames["labels"], pred, true)]
        rows.append(action_arrows(frames["images"], pred, true, labels=labels, columns=len(labels), tile=160))
    return np.concatenate(rows)


def ablation_chart(points: dict[str, list[tuple[float, float, float | None, float | None]]], *,
                   title: str) -> np.ndarray:
    """Mean test MSE against the ablated quantity per task, with its CI bounds as thin lines around it."""
    curves: dict[str, list[tuple[float, float]]] = {}
    for task, rows in points.items():
        curves[f"{task} mean"] = [(x, m) for x, m, _, _ in rows]
        curves[f"{task} 95% CI low"] = [(x, lo) for x, _, lo, _ in rows if lo is not None]
        curves[f"{task} 95% CI high"] = [(x, hi) for x, _, _, hi in rows if hi is not None]
    return learning_curves(curves, title=title, log_y=True)
