"""What a run writes and reads back: checkpoint.pt (to resume), encoder.pt and policy.pt (weights only).

Every file is a plain dict of tensors and JSON-like values, saved atomically (temp
name ``.<name>.tmp-<pid>``, then rename; ``remove_temporary`` clears what a kill left)
and loaded with ``torch.load(weights_only=True)``; no pickled objects. Each carries
``format`` and ``format_version`` so a wrong file is named as such instead of failing
deep inside ``load_state_dict``, and ``tensors_sha256`` (``tensors_sha256()``), so a
damaged file is refused rather than resumed. Weights holding NaN or inf are neither
saved nor loaded.

Version 2 added ``tensors_sha256``; version 1 files load with a warning, unchecked.

* ``checkpoint.pt``: config, step, data position, model and optimizer state.
* ``encoder.pt``: the pretrained conv stack, torchvision ``features.N`` keys.
* ``policy.pt``: the BC policy, with the action space it predicts in.
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Iterator
from pathlib import Path

import torch
from torch import nn

from playful.train.config import TrainConfig
from playful.train.encoder import copy_convs, load_state_file

log = logging.getLogger(__name__)

__all__ = ["CHECKPOINT", "ENCODER", "POLICY", "init_convs", "load_checkpoint", "load_policy", "remove_temporary",
           "save", "tensors_sha256"]

CHECKPOINT, ENCODER, POLICY = "checkpoint.pt", "encoder.pt", "policy.pt"
FORMAT_VERSION = 2  # 2: tensors_sha256
_FORMATS = {CHECKPOINT: "playful-checkpoint", ENCODER: "playful-encoder", POLICY: "playful-policy"}
_TMP = ".{name}.tmp-{pid}"


def _tensors(value, path: str = "") -> Iterator[tuple[str, torch.Tensor]]:
    """(key path, tensor) of every tensor in nested dicts, lists and tuples; dict keys in sorted order."""
    if isinstance(value, torch.Tensor):
        yield path, value
    elif isinstance(value, dict):
        for key in sorted(value, key=repr):
            yield from _tensors(value[key], f"{path}/{key!r}")
    elif isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            yield from _tensors(item, f"{path}/{i}")


def tensors_sha256(payload: dict) -> str:
    """sha256 over every tensor of ``payload``: its key path, dtype, shape and bytes, in a stable order."""
    digest = hashlib.sha256()
    for key, tensor in _tensors(payload):
        tensor = tensor.detach().cpu().contiguous()
        digest.update(f"{key}|{tensor.dtype}|{tuple(tensor.shape)}\n".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy())
    return digest.hexdigest()


def _not_finite(payload: dict) -> tuple[int, int, str | None]:
    """(floating tensors holding NaN or inf, floating tensors, the first such key path)."""
    floats = [(k, t) for k, t in _tensors(payload) if t.is_floating_point()]
    bad = [k for k, t in floats if not bool(torch.isfinite(t).all())]
    return len(bad), len(floats), (bad[0] if bad else None)


def save(path: Path, payload: dict) -> None:
    """Write ``payload`` with its format tag and tensor checksum, atomically; FloatingPointError (and nothing
    written) when a weight holds NaN or inf."""
    path = Path(path)
    bad, total, first = _not_finite(payload)
    if bad:
        raise FloatingPointError(f"{path}: not saved, {bad} of {total} tensors hold NaN or inf (first {first}): "
                                 "the training diverged; lower --lr (--resume starts from the last good checkpoint)")
    tmp = path.with_name(_TMP.format(name=path.name, pid=os.getpid()))
    try:
        torch.save({"format": _FORMATS[path.name], "format_version": FORMAT_VERSION, **payload,
                    "tensors_sha256": tensors_sha256(payload)}, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def remove_temporary(folder: Path) -> list[Path]:
    """Delete the temporary files a save killed midway left in ``folder``; returns them.

    Called as a run starts: one run writes a folder at a time, so no save is in progress.
    """
    found = [p for name in _FORMATS for p in Path(folder).glob(_TMP.format(name=name, pid="*"))
             if p.name.rpartition("-")[2].isdigit()]
    for p in found:
        log.info("removing %s, left by a save that was stopped", p)
        p.unlink(missing_ok=True)
    return found


def _load(path: Path, *kinds: str) -> dict:
    """A run file of one of ``kinds`` (CHECKPOINT, ENCODER, POLICY), told apart by its format tag, its
    tensors checked against their sha256 and for NaN."""
    state = load_state_file(path, kinds[0] if len(kinds) == 1 else "--init")
    fmt, expected = state.get("format"), [_FORMATS[k] for k in kinds]
    if fmt not in expected:
        raise ValueError(f"{path}: format {fmt!r}, expected {' or '.join(map(repr, expected))} "
                         f"(a playful {' or '.join(kinds)})")
    version = state.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= FORMAT_VERSION:
        raise ValueError(f"{path}: format_version {version!r}; this playful reads versions 1 to {FORMAT_VERSION}")
    _check_tensors(path, state, version)
    return state


def _check_tensors(path: Path, state: dict, version: int) -> None:
    saved = state.get("tensors_sha256")
    if saved is None and version == 1:
        log.warning("%s: format_version 1 carries no tensor checksum; loaded unchecked", path)
    elif saved != tensors_sha256(state):
        raise ValueError(f"{path}: its tensors do not match the tensors_sha256 saved with them "
                         f"({'missing' if saved is None else 'a different sum'}): the file is damaged; "
                         "resume from a copy, or start the run afresh with --overwrite")
    bad, total, first = _not_finite(state)
    if bad:
        raise ValueError(f"{path}: {bad} of {total} tensors hold NaN or inf (first {first}); this file holds no "
                         "usable weights: start the run afresh with --overwrite, or use another file")


def load_checkpoint(run: Path, config: TrainConfig) -> dict:
    """The run's checkpoint.pt, checked against ``config``: same objective, layers and batch."""
    path = Path(run) / CHECKPOINT
    state = _load(path, CHECKPOINT)
    _check_position(path, state)
    saved = state.get("config", {})
    for name in ("objective", "layers", "batch_size", "image_size", "seed"):
        if saved.get(name) != getattr(config, name):
            raise ValueError(f"{path}: written with --{name.replace('_', '-')} {saved.get(name)!r}, "
                             f"but this run has {getattr(config, name)!r}; resume with the same options "
                             "or start a new --out")
    return state


def _check_position(path: Path, state: dict) -> None:
    """ValueError naming ``path`` when its step, data position or state dicts are not what save_checkpoint wrote."""
    step, data = state.get("step"), state.get("data")
    if not isinstance(step, int) or isinstance(step, bool) or step < 0:
        raise ValueError(f"{path}: step is {step!r}, expected a whole number of steps >= 0; the file is damaged")
    if not (isinstance(data, dict) and set(data) == {"epoch", "batch"}
            and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in data.values())):
        raise ValueError(f"{path}: data is {data!r}, expected {{'epoch': int, 'batch': int}}; the file is damaged")
    for name in ("config", "model", "optimizer"):
        if not isinstance(state.get(name), dict):
            raise ValueError(f"{path}: {name} is a {type(state.get(name)).__name__}, expected a dict; "
                             "the file is damaged")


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
