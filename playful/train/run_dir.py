"""The run directory: config.json, metrics.jsonl (and TensorBoard events when tensorboard is installed).

    runs/NAME/config.json      every option, the shard manifest fingerprint, the init used
    runs/NAME/metrics.jsonl    one JSON object per logged step: step, loss, lr, images_per_s, ...
    runs/NAME/checkpoint.pt    see playful.train.checkpoint
    runs/NAME/encoder.pt | policy.pt
    runs/NAME/eval-<split>.json  written by play eval
    runs/NAME/error.json       written by play experiment when the run failed
    runs/NAME/probe-<set>.json play experiment's linear probe of encoder.pt

A folder holding only config.json (and metrics.jsonl) is a run that stopped before its
first checkpoint: a new run replaces it without --overwrite. --overwrite replaces only
a run folder (``RUN_FOLDER``: a playful config.json, and only the names above).
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

from playful import __version__
from playful.atomic import write_json_atomic
from playful.overwrite import Output, check_replaceable, json_record
from playful.train.checkpoint import CHECKPOINT, ENCODER, POLICY, remove_temporary
from playful.train.config import TrainConfig

log = logging.getLogger(__name__)

__all__ = ["CONFIG_FILE", "METRICS_FILE", "RUN_FOLDER", "check_run", "prepare_run", "read_metrics",
           "write_metrics"]

CONFIG_FILE, METRICS_FILE = "config.json", "metrics.jsonl"
_RUN_FILES = (CONFIG_FILE, METRICS_FILE, CHECKPOINT, ENCODER, POLICY)
_METRICS_TMP = f".{METRICS_FILE}.tmp"
_SAVED = (CHECKPOINT, ENCODER, POLICY)  # a run that wrote none of these stopped before its first checkpoint


def _not_a_run(folder: Path) -> str | None:
    """None when ``folder``'s config.json is one prepare_run wrote, else why not."""
    record, why = json_record(folder / CONFIG_FILE)
    if record is None:
        return why
    config = record.get("config")
    if not (isinstance(config, dict) and "objective" in config and "software_version" in record):
        return f"{CONFIG_FILE} is not a playful run's (no software_version and config.objective)"
    return None


RUN_FOLDER = Output("a playful run folder",
                    (*_RUN_FILES, "eval-*.json", "error.json", "probe-*.json", "tensorboard", "*.partial", ".*.tmp",
                     ".*.tmp-*"),
                    _not_a_run)


def check_run(config: TrainConfig, *, resuming: bool) -> list[str]:
    """The run files already in ``config.out``; ValueError when they may not be replaced or continued.

    Read-only, so every DDP rank can call it and fail alike instead of waiting for rank 0.
    """
    out = config.out
    existing = [n for n in _RUN_FILES if (out / n).exists()]
    if not existing or resuming:
        return existing
    if config.overwrite:
        check_replaceable(out, RUN_FOLDER)
    elif (reason := _not_a_run(out)) is not None:
        raise ValueError(f"{out} holds {', '.join(existing)} but is not a playful run folder ({reason}); "
                         "choose another --out")
    elif any(n in _SAVED for n in existing):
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
    if existing and not resuming:  # --overwrite, or a run that stopped before its first checkpoint
        log.info("%s: replacing %s", out, ", ".join(existing))
        for name in existing:
            (out / name).unlink()
        shutil.rmtree(out / "tensorboard", ignore_errors=True)
    if out.is_dir():  # what a kill in the middle of a save left
        remove_temporary(out)
        (out / _METRICS_TMP).unlink(missing_ok=True)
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
    tmp = out / _METRICS_TMP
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
