"""What a run writes and reads back: checkpoint.pt (to resume), encoder.pt and policy.pt (weights only).

Every file is a plain dict of tensors and JSON-like values, saved atomically (temp
name, then rename) and loaded with ``torch.load(weights_only=True)``; no pickled
objects. Each carries ``format`` and ``format_version`` so a wrong file is named as
such instead of failing deep inside ``load_state_dict``.

* ``checkpoint.pt``: config, step, data position, model and optimizer state.
* ``encoder.pt``: the pretrained conv stack, torchvision ``features.N`` keys.
* ``policy.pt``: the BC policy, with the action space it predicts in.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import nn

from playful.train.config import TrainConfig
from playful.train.encoder import copy_convs, load_state_file

__all__ = ["CHECKPOINT", "ENCODER", "POLICY", "init_convs", "load_checkpoint", "load_policy", "save"]

CHECKPOINT, ENCODER, POLICY = "checkpoint.pt", "encoder.pt", "policy.pt"
FORMAT_VERSION = 1
_FORMATS = {CHECKPOINT: "playful-checkpoint", ENCODER: "playful-encoder", POLICY: "playful-policy"}


def save(path: Path, payload: dict) -> None:
    """Write ``payload`` with its format tag, atomically."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        torch.save({"format": _FORMATS[path.name], "format_version": FORMAT_VERSION, **payload}, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _load(path: Path, *kinds: str) -> dict:
    """A run file of one of ``kinds`` (CHECKPOINT, ENCODER, POLICY), told apart by its format tag."""
    state = load_state_file(path, kinds[0] if len(kinds) == 1 else "--init")
    fmt, expected = state.get("format"), [_FORMATS[k] for k in kinds]
    if fmt not in expected:
        raise ValueError(f"{path}: format {fmt!r}, expected {' or '.join(map(repr, expected))} "
                         f"(a playful {' or '.join(kinds)})")
    if not isinstance(state.get("format_version"), int) or state["format_version"] > FORMAT_VERSION:
        raise ValueError(f"{path}: format_version {state.get('format_version')!r}; "
                         f"this playful reads versions up to {FORMAT_VERSION}")
    return state


def load_checkpoint(run: Path, config: TrainConfig) -> dict:
    """The run's checkpoint.pt, checked against ``config``: same objective, layers and batch."""
    path = Path(run) / CHECKPOINT
    state = _load(path, CHECKPOINT)
    saved = state.get("config", {})
    for name in ("objective", "layers", "batch_size", "image_size", "seed"):
        if saved.get(name) != getattr(config, name):
            raise ValueError(f"{path}: written with --{name.replace('_', '-')} {saved.get(name)!r}, "
                             f"but this run has {getattr(config, name)!r}; resume with the same options "
                             "or start a new --out")
    return state


def load_model_state(model: nn.Module, state: dict, path: Path) -> None:
    try:
        model.load_state_dict(state)
    except (RuntimeError, KeyError, TypeError) as exn:
        raise ValueError(f"{path}: weights do not fit this model ({str(exn).splitlines()[0][:300]})") from None


def load_policy(path: Path) -> dict:
    """policy.pt of a BC run (or its run directory)."""
    path = Path(path)
    return _load(path / POLICY if path.is_dir() else path, POLICY)


def init_convs(features: nn.Sequential, init: str, layers: int) -> str:
    """Initialise a conv stack (BC's policy or a pretraining encoder) from ``init``; returns what was loaded.

    ``scratch`` leaves PyTorch's default init. ``imagenet:PATH`` (a torchvision AlexNet
    state dict) and a ``policy.pt`` (or a BC run directory) fill every conv of ``features``,
    the policy's head is not copied. An ``encoder.pt`` (or a pretraining run directory)
    copies the convs it pretrained, which must be ``layers``.
    """
    if init == "scratch":
        return "scratch"
    convs = sum(isinstance(m, nn.Conv2d) for m in features)
    if init.startswith("imagenet:"):
        path = Path(init.removeprefix("imagenet:"))
        state = load_state_file(path, "--init imagenet")
        copy_convs(features, state.get("state_dict", state), convs, source=str(path))
        return f"imagenet:{path} ({convs} convs)"
    path, state = _init_file(init)
    if state["format"] == _FORMATS[POLICY]:
        weights = {k.removeprefix("policy."): v for k, v in state["state_dict"].items()
                   if k.startswith("policy.features.")}
        copy_convs(features, weights, convs, source=str(path))
        return f"{path} ({convs} convs, {state.get('objective')} policy)"
    if state.get("layers") != layers:
        raise ValueError(f"{path}: pretrained {state.get('layers')!r} convs, but --layers is {layers}; "
                         f"pass --layers {state.get('layers')} to start from it")
    copy_convs(features, state["state_dict"], layers, source=str(path))
    return f"{path} ({layers} convs, {state.get('objective')})"


def _init_file(init: str) -> tuple[Path, dict]:
    """The encoder.pt or policy.pt that ``--init`` names: the file, or the one in a run directory."""
    path = Path(init)
    if path.is_dir():
        found = [path / name for name in (ENCODER, POLICY) if (path / name).is_file()]
        if not found:
            raise ValueError(f"--init {path}: the folder holds neither {ENCODER} nor {POLICY}; pass a finished "
                             "pretraining or bc run folder, or one of those files")
        path = found[0]
    elif not path.exists():
        raise ValueError(f"--init {init!r}: no such file or folder; pass scratch, imagenet:PATH, a run folder, "
                         f"or an {ENCODER} or {POLICY}")
    return path, _load(path, ENCODER, POLICY)
