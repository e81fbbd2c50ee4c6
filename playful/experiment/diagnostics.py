"""What explains an outcome: headroom (oracle floor, mean action, BC's train/test gap), probes, weight movement.

* ``mean_action``: test MSE of always predicting the train split's mean action, the
  score of a policy that ignores the image.
* ``oracle`` (``oracle.py``): regression from the true scene state, the floor no image
  model can beat; only where the videos carry synthetic truth.
* ``probes``: ridge from frozen features to the action, for a random encoder, every
  pretrained one (seed 0) and the ImageNet one when given.
* ``levelled``: whether a curve has stopped falling, the mean of its last fifth of
  steps against the fifth before (pretraining loss; BC's validation MSE).
* ``weight_change``: how far pretraining and BC moved each conv, relative to where
  the run started (``||w_end - w_start|| / ||w_start||``).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch

from playful.atomic import write_json_atomic
from playful.shards.format import INDEX_FILE
from playful.train.encoder import CONV_INDEX

log = logging.getLogger(__name__)

__all__ = ["levelled", "mean_action", "oracle_floor", "probes", "run_weight_change", "weight_change"]


def mean_action(shards: Path) -> dict:
    """{"test_mse", "train_mean"}: the constant prediction of the train split's mean action."""
    rows = pq.read_table(Path(shards) / INDEX_FILE,
                         columns=["split", "action", "action_valid", "is_context"]).to_pylist()
    home = [r for r in rows if r["action_valid"] and not r["is_context"]]
    train = np.array([r["action"] for r in home if r["split"] == "train"], dtype=np.float64)
    test = np.array([r["action"] for r in home if r["split"] == "test"], dtype=np.float64)
    mean = train.mean(axis=0)
    return {"test_mse": float(np.square(test - mean).mean()), "train_mean": mean.tolist()}


def oracle_floor(shards: Path, videos: Path | None) -> dict:
    """The oracle's scores, or {"unavailable": reason} where the data has no synthetic truth."""
    if videos is None:
        return {"unavailable": "n/a: the shard sets were given without their videos, so there is no scene truth"}
    from playful.experiment.oracle import oracle

    try:
        return oracle(shards, videos).to_json_dict()
    except ValueError as err:
        return {"unavailable": f"n/a: {err}"}


def probes(shards: Path, encoders: dict[str, tuple[str, object]], image_size: int) -> dict[str, dict]:
    """Name -> linear-probe result for each encoder spec: ("random", layers), ("file", path), ("imagenet", path).

    A pretrained encoder's probe is cached beside it (``probe-<set>.json``) until the file changes."""
    from playful.experiment.probe import METHOD, encoder_from_file, imagenet_encoder, linear_probe, random_encoder

    results = {}
    for name, (kind, arg) in encoders.items():
        cache = Path(arg).with_name(f"probe-{Path(shards).name}.json") if kind == "file" else None
        key = {"method": METHOD, "shards": str(shards), "image_size": image_size,
               "encoder_mtime_ns": Path(arg).stat().st_mtime_ns if cache is not None else None}
        if cache is not None and cache.is_file():
            saved = json.loads(cache.read_text())
            if saved.get("key") == key:
                results[name] = saved["probe"]
                continue
        try:
            encoder = (random_encoder(arg, 0) if kind == "random" else encoder_from_file(arg) if kind == "file"
                       else imagenet_encoder(arg, 3))
            results[name] = linear_probe(encoder, shards, image_size=image_size).to_json_dict()
        except (ValueError, OSError) as err:
            results[name] = {"unavailable": f"n/a: {err}"}
            continue
        if cache is not None:
            write_json_atomic(cache, {"key": key, "probe": results[name]})
    return results


def _convs(state: dict[str, torch.Tensor], prefix: str) -> dict[int, torch.Tensor]:
    return {k + 1: state[f"{prefix}{i}.weight"] for k, i in enumerate(CONV_INDEX) if f"{prefix}{i}.weight" in state}


def weight_change(start: dict[str, torch.Tensor], end: dict[str, torch.Tensor], *, start_prefix: str,
                  end_prefix: str) -> dict[str, float]:
    """conv k -> ||end - start|| / ||start|| of its weight, over the convs both state dicts hold."""
    a, b = _convs(start, start_prefix), _convs(end, end_prefix)
    return {f"conv{k}": float((b[k].float() - a[k].float()).norm() / a[k].float().norm().clamp_min(1e-12))
            for k in sorted(a) if k in b}


def run_weight_change(config) -> dict[str, float]:
    """How far the run of ``config`` (a TrainConfig whose weights exist) moved its convs from its start."""
    from playful.train.checkpoint import ENCODER, POLICY
    from playful.train.data import open_shards
    from playful.train.loop import build_model

    torch.manual_seed(config.seed)  # as train() does, so this is the run's starting point
    model, _ = build_model(config, open_shards(config.shards))
    pretraining = config.objective != "bc"
    start = model.state_dict()
    end = torch.load(config.out / (ENCODER if pretraining else POLICY), map_location="cpu", weights_only=True)
    if pretraining:
        return weight_change(start, end["state_dict"], start_prefix="encoder.features.", end_prefix="features.")
    return weight_change(start, end["state_dict"], start_prefix="policy.features.", end_prefix="policy.features.")


def levelled(rows: list[dict], key: str) -> dict:
    """{"before", "last", "change"}: ``key``'s mean over the last fifth of the logged steps, the fifth before,
    and their relative change (near 0: levelled off; negative: still falling)."""
    points = [(r["step"], r[key]) for r in rows if key in r]
    if len(points) < 5:
        return {"unavailable": f"{len(points)} logged value(s) of {key}, 5 needed"}
    end = points[-1][0]
    last = [v for step, v in points if step > 0.8 * end]
    before = [v for step, v in points if 0.6 * end < step <= 0.8 * end]
    if not last or not before:
        return {"unavailable": f"too few logged values of {key} in the last two fifths"}
    b, a = float(np.mean(before)), float(np.mean(last))
    return {"before": b, "last": a, "change": (a - b) / abs(b) if b else float("nan")}
