"""The AlexNet conv stack the paper pretrains and fine-tunes, and loading weights into it.

Module indices follow torchvision's ``AlexNet.features`` exactly, so a state dict's
``features.N.weight`` keys mean the same thing here, in ``encoder.pt`` and in a
user's torchvision ImageNet checkpoint:

    0 C64(11, s4, p2)  1 ReLU  2 MaxPool(3, s2)
    3 C192(5, p2)      4 ReLU  5 MaxPool(3, s2)
    6 C384(3, p1)      7 ReLU
    8 C256(3, p1)      9 ReLU
   10 C256(3, p1)     11 ReLU 12 MaxPool(3, s2)

Pretraining uses the first ``layers`` convs (the paper's best is 3: C64-C192-C384),
each with its ReLU, and global average pooling. BC uses all five convs and the final
max-pool (``Policy``).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

__all__ = ["CONV_INDEX", "AlexNetEncoder", "Policy", "alexnet_features", "copy_convs", "load_state_file"]

CONV_INDEX = (0, 3, 6, 8, 10)  # features.N of conv k (1-based k = position + 1)
CONV_WIDTH = (64, 192, 384, 256, 256)


def alexnet_features(layers: int, *, final_pool: bool = False) -> nn.Sequential:
    """torchvision's AlexNet ``features`` up to the ReLU of conv ``layers`` (1..5)."""
    if not 1 <= layers <= 5:
        raise ValueError(f"layers must be 1..5 AlexNet convs, got {layers}")
    full = [nn.Conv2d(3, 64, 11, stride=4, padding=2), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2),
            nn.Conv2d(64, 192, 5, padding=2), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2),
            nn.Conv2d(192, 384, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(384, 256, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(256, 256, 3, padding=1), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2)]
    cut = CONV_INDEX[layers - 1] + 2
    return nn.Sequential(*full[:cut + (1 if final_pool and layers == 5 else 0)])


class AlexNetEncoder(nn.Module):
    """(B, 3, S, S) normalised images -> (B, dim) globally pooled features of the first ``layers`` convs."""

    def __init__(self, layers: int = 3):
        super().__init__()
        self.layers, self.dim = layers, CONV_WIDTH[layers - 1]
        self.features = alexnet_features(layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x).mean(dim=(2, 3))


class Policy(nn.Module):
    """BC: all five convs, the final max-pool, global average pooling and one linear layer to the 3-D action."""

    def __init__(self):
        super().__init__()
        self.features = alexnet_features(5, final_pool=True)
        self.head = nn.Linear(CONV_WIDTH[-1], 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, 3, S, S) -> (B, 3)
        return self.head(self.features(x).mean(dim=(2, 3)))


def load_state_file(path: str | Path, what: str) -> dict:
    """A checkpoint file as a dict, loaded with ``weights_only=True``; ValueError naming the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{what} {path}: no such file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exn:  # corrupt, truncated, a pickle of arbitrary objects, not a torch file
        raise ValueError(f"{what} {path}: not a loadable weights-only torch file ({type(exn).__name__}: "
                         f"{str(exn).splitlines()[0][:200] if str(exn) else ''})") from None
    if not isinstance(state, dict):
        raise ValueError(f"{what} {path}: holds a {type(state).__name__}, expected a dict")
    return state


def copy_convs(features: nn.Sequential, state: dict, layers: int, *, source: str) -> None:
    """Copy convs 1..``layers`` from a ``features.N.*`` state dict into ``features`` (a torchvision-layout stack).

    Keys may carry a ``features.`` prefix (torchvision, encoder.pt) or not; a missing key or a
    shape that differs is a ValueError naming ``source``.
    """
    own = features.state_dict()
    found = {}
    for index in CONV_INDEX[:layers]:
        for part in ("weight", "bias"):
            name = f"{index}.{part}"
            value = state.get(f"features.{name}", state.get(name))
            if not isinstance(value, torch.Tensor):
                raise ValueError(f"{source}: no tensor 'features.{name}' (conv {CONV_INDEX.index(index) + 1}); "
                                 f"it holds {len(state)} entries such as {sorted(state)[:4]}")
            if value.shape != own[name].shape:
                raise ValueError(f"{source}: 'features.{name}' has shape {tuple(value.shape)}, "
                                 f"expected {tuple(own[name].shape)} (AlexNet conv {CONV_INDEX.index(index) + 1})")
            found[name] = value
    features.load_state_dict(found, strict=False)
