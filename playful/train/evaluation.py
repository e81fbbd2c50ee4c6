"""``play eval``: a BC policy's held-out action error on one split, the paper's Table 1 metric.

MSE is the mean over samples and the three components of (predicted - true)^2, in
the action space the policy was trained in (``policy.pt`` keeps it): the stored,
normalised actions by default, so figures compare across runs on the same shards.
Cosine and angle are taken over samples whose true action moves (as in training).
Frames are evaluated on the deterministic centre view, with no augmentation.
"""

from __future__ import annotations

import logging
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Iterator

import torch
import torch.nn.functional as F
import webdataset as wds

from playful.atomic import write_json_atomic
from playful.shards import readers
from playful.train.augment import center_view
from playful.train.checkpoint import load_model_state, load_policy
from playful.train.config import EvalConfig
from playful.train.device import pick_device
from playful.train.objectives import STILL, BehaviourCloning, channels_last

log = logging.getLogger(__name__)

__all__ = ["EvalResult", "EvalRow", "Tally", "evaluate", "load_policy_model", "predict_samples", "split_mse",
           "split_tally"]


@dataclass
class Tally:
    """Running sums for one group of samples."""

    samples: int = 0
    squared_error: float = 0.0
    moving: int = 0
    cosine: float = 0.0
    angle: float = 0.0

    def add(self, pred: torch.Tensor, true: torch.Tensor) -> None:
        self.samples += len(true)
        self.squared_error += float((pred - true).square().sum())
        moving = true.norm(dim=-1) > STILL
        cos = F.cosine_similarity(pred[moving], true[moving], dim=-1).clamp(-1, 1)
        self.moving += int(moving.sum())
        self.cosine += float(cos.sum())
        self.angle += float(torch.rad2deg(torch.arccos(cos)).sum())

    def summary(self) -> dict:
        n, m = max(self.samples, 1), max(self.moving, 1)
        return {"samples": self.samples, "moving_samples": self.moving, "mse": self.squared_error / (3 * n),
                "cosine": self.cosine / m if self.moving else None,
                "angle_deg": self.angle / m if self.moving else None}


@dataclass(frozen=True)
class EvalRow:
    """The scores of one recording: an entry of ``eval-<split>.json``'s ``recordings``."""

    recording: str  # its name, e.g. GX010001
    env: str
    samples: int
    moving_samples: int
    mse: float
    cosine: float | None  # None: no true action moves
    angle_deg: float | None

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping) -> EvalRow:
        return cls(**{f.name: d[f.name] for f in fields(cls)})


@dataclass(frozen=True)
class EvalResult:
    """What ``play eval`` writes to ``eval-<split>.json``: the scores of a split and of each recording."""

    run: str
    shards: str
    split: str
    action_space: str
    samples: int
    moving_samples: int
    mse: float
    cosine: float | None  # None: no true action moves
    angle_deg: float | None
    recordings: tuple[EvalRow, ...] = ()  # sorted by name

    def to_json_dict(self) -> dict:
        return asdict(self) | {"recordings": [r.to_dict() for r in self.recordings]}

    @classmethod
    def from_json_dict(cls, d: Mapping) -> EvalResult:
        """From ``eval-<split>.json``'s object; ValueError naming a missing field."""
        missing = [f.name for f in fields(cls) if f.name not in d]
        if missing or not isinstance(d["recordings"], list):
            raise ValueError(f"an eval result needs {', '.join(missing or ['recordings as a list'])}")
        try:
            rows = tuple(EvalRow.from_dict(r) for r in d["recordings"])
        except (KeyError, TypeError) as err:
            raise ValueError(f"an eval result's recordings need every field of a row: {err}") from err
        return cls(**{f.name: d[f.name] for f in fields(cls) if f.name != "recordings"}, recordings=rows)


def load_policy_model(path: Path) -> tuple[BehaviourCloning, dict]:
    """The BC module of a run directory or policy.pt, in eval mode on the CPU."""
    state = load_policy(path)
    model = BehaviourCloning()
    load_model_state(model, state["state_dict"], Path(path))
    return model.eval(), state


def _predictions(model: BehaviourCloning, shards: Path, split: str, image_size: int, device: torch.device,
                 batch_size: int, *, meta: bool = False) -> Iterator[tuple[torch.Tensor, torch.Tensor, dict]]:
    """(predicted (B, 3), true (B, 3), batch) on the CPU, in the model's action space, for every valid action
    of ``split`` in shard order; frames on the deterministic centre view."""
    reader = readers.actions(readers.shard_urls(shards, split), shuffle=0, meta=meta).compose(
        wds.batched(batch_size, collation_fn=readers.collate, partial=True))
    for batch in reader:
        x = center_view(batch["image"].to(device), image_size)
        pred = model.policy(channels_last(x)).float().cpu()
        yield pred, model.targets(batch["action"].to(device)).cpu(), batch


@torch.no_grad()
def split_tally(model: BehaviourCloning, shards: Path, split: str, image_size: int, device: torch.device,
                batch_size: int) -> Tally:
    """The errors of ``model`` over ``split``, evaluated in eval mode; the model's mode is restored after."""
    was_training = model.training
    model.eval()
    try:
        tally = Tally()
        for pred, true, _ in _predictions(model, shards, split, image_size, device, batch_size):
            tally.add(pred, true)
        return tally
    finally:
        model.train(was_training)


def split_mse(model: BehaviourCloning, shards: Path, split: str, image_size: int, device: torch.device,
              batch_size: int) -> float:
    """The action MSE of ``model`` on ``split`` (the ``play eval`` figure), e.g. BC's validation curve."""
    tally = split_tally(model, shards, split, image_size, device, batch_size)
    if tally.samples == 0:
        raise ValueError(f"{shards}: split {split!r} has no sample with a valid action")
    return tally.summary()["mse"]


@torch.no_grad()
def evaluate(config: EvalConfig) -> EvalResult:
    """Predict every valid action of ``config.split`` and tally errors overall and per recording."""
    model, state = load_policy_model(config.run)
    device = pick_device(config.device)
    model.to(device)
    overall, per_recording, envs = Tally(), defaultdict(Tally), {}
    for pred, true, batch in _predictions(model, config.shards, config.split, int(state["image_size"]), device,
                                          config.batch_size, meta=True):
        overall.add(pred, true)
        for i, meta in enumerate(batch["meta"]):
            per_recording[meta["recording_name"]].add(pred[i:i + 1], true[i:i + 1])
            envs[meta["recording_name"]] = meta["env"]
    if overall.samples == 0:
        raise ValueError(f"{config.shards}: split {config.split!r} has no sample with a valid action")
    rows = tuple(EvalRow(recording=name, env=envs[name], **t.summary()) for name, t in sorted(per_recording.items()))
    result = EvalResult(str(config.run), str(config.shards), config.split, state.get("action_space", "stored"),
                        **overall.summary(), recordings=rows)
    run_dir = config.run if config.run.is_dir() else config.run.parent
    write_json_atomic(run_dir / f"eval-{config.split}.json", result.to_json_dict())
    return result


@torch.no_grad()
def predict_samples(run: Path, shards: Path, split: str, *, limit: int) -> dict:
    """The first ``limit`` valid-action samples of ``split`` in shard order, for figures:
    {"keys", "images" (N, 3, H, W) uint8, "predicted" (N, 3), "true" (N, 3)} in the policy's action space."""
    model, state = load_policy_model(run)
    reader = readers.actions(readers.shard_urls(shards, split), shuffle=0)
    samples = [s for _, s in zip(range(limit), reader)]
    if not samples:
        raise ValueError(f"{shards}: split {split!r} has no sample with a valid action")
    batch = readers.collate(samples)
    pred = model.policy(center_view(batch["image"], int(state["image_size"]))).float()
    return {"keys": batch["key"], "images": batch["image"], "predicted": pred, "true": model.targets(batch["action"])}
