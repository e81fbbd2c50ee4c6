"""The run directory: config.json, metrics.jsonl (and TensorBoard events when tensorboard is installed).

    runs/NAME/config.json      every option, the shard manifest fingerprint, the init used
    runs/NAME/metrics.jsonl    one JSON object per logged step: step, loss, lr, images_per_s, ...
    runs/NAME/checkpoint.pt    see playful.train.checkpoint
    runs/NAME/encoder.pt | policy.pt
    runs/NAME/eval-<split>.json  written by play eval
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

from playful import __version__
from playful.ingest.catalog import write_json_atomic
from playful.train.checkpoint import CHECKPOINT
from playful.train.config import TrainConfig

log = logging.getLogger(__name__)

__all__ = ["CONFIG_FILE", "METRICS_FILE", "check_run", "prepare_run", "read_metrics", "write_metrics"]

CONFIG_FILE, METRICS_FILE = "config.json", "metrics.jsonl"
_RUN_FILES = (CONFIG_FILE, METRICS_FILE, CHECKPOINT, "encoder.pt", "policy.pt")


def check_run(config: TrainConfig, *, resuming: bool) -> list[str]:
    """The run files already in ``config.out``; ValueError when they may not be replaced or continued.

    Read-only, so every DDP rank can call it and fail alike instead of waiting for rank 0.
    """
    out = config.out
    existing = [n for n in _RUN_FILES if (out / n).exists()]
    if existing and not (resuming or config.overwrite):
        hint = "--resume to continue it" if (out / CHECKPOINT).exists() else "another --out"
        raise ValueError(f"{out} already holds a run ({', '.join(existing)}); pass {hint}, or --overwrite")
    return existing


def prepare_run(config: TrainConfig, shards, *, init: str, resumed_from: int) -> None:
    """Create or reuse ``config.out``; refuse a finished or other run there unless --resume or --overwrite.

    ``resumed_from`` is the step of the checkpoint being continued (0: a new run).
    """
    out = config.out
    resuming = resumed_from > 0
    existing = check_run(config, resuming=resuming)
    if config.overwrite and not resuming:
        for name in existing:
            (out / name).unlink()
        shutil.rmtree(out / "tensorboard", ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    if resuming:
        _truncate_metrics(out, resumed_from)
    write_json_atomic(out / CONFIG_FILE, {
        "software_version": __version__, "config": config.to_json_dict(), "init": init,
        "shards": {"folder": str(shards.folder), "manifest_sha256": shards.fingerprint, "offset": shards.offset,
                   "action_mean": shards.action_mean, "action_std": shards.action_std}})


def _truncate_metrics(out: Path, step: int) -> None:
    """Drop rows logged after the checkpoint we resume from: those steps run again."""
    rows = [r for r in read_metrics(out) if r.get("step", 0) <= step]
    tmp = out / f".{METRICS_FILE}.tmp"
    tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))
    tmp.replace(out / METRICS_FILE)


def write_metrics(out: Path, rows: list[dict]) -> None:
    """Append rows to metrics.jsonl (flushed at once, so a crash keeps them) and to TensorBoard if present."""
    if not rows:
        return
    with open(out / METRICS_FILE, "a") as f:
        f.write("".join(json.dumps(r) + "\n" for r in rows))
    writer = _tensorboard(out)
    if writer is not None:
        for r in rows:
            for k, v in r.items():
                if k != "step" and isinstance(v, (int, float)):
                    writer.add_scalar(k, v, r["step"])
        writer.flush()


_writers: dict = {}


def _tensorboard(out: Path):
    key = str(out)
    if key not in _writers:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard is optional
            _writers[key] = None
        else:
            _writers[key] = SummaryWriter(str(out / "tensorboard"))
    return _writers[key]


def read_metrics(out: Path) -> list[dict]:
    """metrics.jsonl rows; an unreadable last line (a crash mid-write) is skipped."""
    path = Path(out) / METRICS_FILE
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:
            log.warning("%s: skipped a line that is not JSON", path)
    return rows
