"""Training batches from shards: the objective's reader view, batched in DataLoader workers, as a resumable stream.

The stream is a sequence of epochs; epoch e is one pass over this rank's shards in
the order ``playful.shards.readers`` derives from (seed, e). With the same seed, world
size and worker count, batch b of epoch e is always the same batch, so a checkpoint
stores only (epoch, batch) and resuming skips to it. Ranks read disjoint shards
(``split_by_node``) and run the same number of steps, cycling their own shards, so
no rank waits for a last batch another rank does not have.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass
from itertools import count
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np
import torch
import webdataset as wds
from torch.utils.data import DataLoader

from playful.shards import readers
from playful.shards.format import MANIFEST_FILE
from playful.train.config import TrainConfig

log = logging.getLogger(__name__)

__all__ = ["DataState", "ShardSet", "batches", "open_shards", "stack_batch"]

IMAGE_FIELDS = ("image", "partner_image")


@dataclass(frozen=True)
class ShardSet:
    """A shard folder's manifest facts the trainer needs."""

    folder: Path
    manifest: dict
    fingerprint: str
    offset: int
    action_mean: list[float] | None
    action_std: list[float] | None

    def urls(self, split: str) -> list[str]:
        return readers.shard_urls(self.folder, split)


def open_shards(folder: Path) -> ShardSet:
    """Read ``manifest.json`` of a shard set; ValueError naming the file when it is missing or wrong."""
    path = Path(folder) / MANIFEST_FILE
    try:
        text = path.read_bytes()
        manifest = json.loads(text)
    except (OSError, ValueError) as exn:
        raise ValueError(f"{path}: cannot read the shard manifest ({exn}); build shards with `play shard`") from None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("options"), dict):
        raise ValueError(f"{path}: not a playful shard manifest (no 'options')")
    fingerprint = hashlib.sha256(text).hexdigest()  # of manifest.json, which holds every shard's sha256
    return ShardSet(Path(folder), manifest, fingerprint, int(manifest["options"].get("offset", 3)),
                    manifest.get("action_mean"), manifest.get("action_std"))


@dataclass
class DataState:
    """Where the stream stands: the epoch and the number of its batches already consumed."""

    epoch: int = 0
    batch: int = 0


def stack_batch(samples: list[dict]) -> dict:
    """``readers.collate`` that also copes with frames of different sizes (recordings of other aspect ratios):
    every image is resized to the first one's (H, W), so a batch always stacks."""
    h, w = samples[0]["image"].shape[1:]
    for s in samples:
        for name in IMAGE_FIELDS:
            if name in s and s[name].shape[1:] != (h, w):
                hwc = np.ascontiguousarray(s[name].permute(1, 2, 0).numpy())
                s[name] = torch.from_numpy(cv2.resize(hwc, (w, h), interpolation=cv2.INTER_AREA)).permute(2, 0, 1)
    return readers.collate(samples)


def make_reader(config: TrainConfig, view: str, shards: ShardSet) -> readers.ShardReader:
    make = {"pairs": readers.pairs, "frames": readers.frames, "actions": readers.actions}[view]
    extra = {"offset": shards.offset} if view == "pairs" else {}
    return make(shards.urls(config.split), shuffle=config.shuffle, seed=config.seed, **extra)


def batches(config: TrainConfig, view: str, shards: ShardSet, state: DataState, *, workers: int = 0,
            pin_memory: bool = False) -> Iterator[dict]:
    """Endless batches of ``config.batch_size`` from ``state`` on; ``state`` is advanced as batches are handed out.

    Raises ValueError when an epoch yields no batch at all (too few samples, or this
    rank got no shard), which would otherwise loop for ever.
    """
    reader = make_reader(config, view, shards)
    pipeline = reader.compose(wds.batched(config.batch_size, collation_fn=stack_batch, partial=False))
    loader = DataLoader(pipeline, batch_size=None, num_workers=workers, pin_memory=pin_memory,
                        prefetch_factor=4 if workers else None)
    for epoch in count(state.epoch):
        reader.set_epoch(epoch)
        skip, state.epoch, state.batch = (state.batch if epoch == state.epoch else 0), epoch, 0
        seen = 0
        for i, batch in enumerate(loader):
            seen += 1
            if i < skip:
                continue  # resuming: already trained on in the run that wrote the checkpoint
            state.batch = i + 1
            yield batch
        if seen == 0:
            raise ValueError(f"{shards.folder}: split {config.split!r} gave no batch of {config.batch_size} "
                             f"{view} in epoch {epoch} (stats {reader.stats.as_dict()}); use a smaller "
                             "--batch-size, more data, or, under torchrun, at least one shard per rank")
        state.epoch, state.batch = epoch + 1, 0
