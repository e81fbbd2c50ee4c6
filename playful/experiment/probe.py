"""Linear probe: ridge from a frozen encoder's pooled features to the action.

It asks how much of the action a representation makes linearly readable before any
fine-tuning, for a random encoder (the reference), each pretrained one and the
ImageNet one. Frames are the deterministic centre view ``play eval`` uses; the
features are centred and scaled by one overall spread (so a unit nearly constant in
the training rooms cannot dominate in unseen ones); the penalty is chosen on the val
split and the test split is scored once.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import webdataset as wds

from playful.experiment.ridge import RidgeScores, fit_and_score
from playful.shards import readers
from playful.train.augment import center_view
from playful.train.checkpoint import init_convs
from playful.train.encoder import AlexNetEncoder, load_state_file
from playful.train.objectives import channels_last

__all__ = ["METHOD", "encoder_from_file", "features", "imagenet_encoder", "linear_probe",
           "random_encoder"]

METHOD = "ridge, centred, one overall scale, penalty on val; RidgeScores"  # part of a cached probe's key


def random_encoder(layers: int, seed: int) -> AlexNetEncoder:
    """PyTorch's default initialisation, as every scratch run starts."""
    torch.manual_seed(seed)
    return AlexNetEncoder(layers).eval()


def encoder_from_file(path: str | Path) -> AlexNetEncoder:
    """The encoder a pretraining run wrote (``encoder.pt``), with as many convs as it pretrained."""
    state = load_state_file(path, "encoder")
    layers = state.get("layers")
    if not isinstance(layers, int):
        raise ValueError(f"{path}: no 'layers' entry; is it an encoder.pt written by play train?")
    encoder = AlexNetEncoder(layers)
    init_convs(encoder.features, str(path), layers)
    return encoder.eval()


def imagenet_encoder(path: str | Path, layers: int) -> AlexNetEncoder:
    """The first ``layers`` convs of a torchvision AlexNet state dict."""
    encoder = AlexNetEncoder(layers)
    init_convs(encoder.features, f"imagenet:{path}", layers)
    return encoder.eval()


@torch.no_grad()
def features(encoder: torch.nn.Module, shards: Path, split: str, *, image_size: int,
             batch_size: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """(features (N, D), actions (N, 3)) of every valid action of ``split``, in shard order."""
    reader = readers.actions(readers.shard_urls(shards, split), shuffle=0).compose(
        wds.batched(batch_size, collation_fn=readers.collate, partial=True))
    xs, ys = [], []
    for batch in reader:
        xs.append(encoder(channels_last(center_view(batch["image"], image_size))).float().numpy())
        ys.append(batch["action"].numpy())
    if not xs:
        raise ValueError(f"{shards}: split {split!r} has no sample with a valid action")
    return np.concatenate(xs).astype(np.float64), np.concatenate(ys).astype(np.float64)


def linear_probe(encoder: torch.nn.Module, shards: Path, *, image_size: int) -> RidgeScores:
    """Ridge on the train split's features, penalty chosen on val, scored on test."""
    encoder = encoder.eval()
    data = {split: features(encoder, shards, split, image_size=image_size) for split in ("train", "val", "test")}
    return fit_and_score(data, per_feature=False)
