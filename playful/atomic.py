"""Files that appear whole or not at all: write under a per-process temporary name, then rename.

A reader never sees a half-written file, and a process killed mid-write leaves only a
``<name>.partial-<pid>`` that the next run can recognise as its dead writer's.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

__all__ = ["PARTIAL", "partial", "write_json_atomic"]

PARTIAL = ".partial"  # <name>.partial-<pid>: being written by process pid


def partial(path: Path) -> Path:
    """This process's temporary name for ``path``."""
    return path.with_name(f"{path.name}{PARTIAL}-{os.getpid()}")


def write_json_atomic(path: Path, record: dict, *, allow_nan: bool = True) -> None:
    """Deterministic, readable JSON under a temporary name, then renamed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = partial(path)
    tmp.write_text(json.dumps(record, indent=2, sort_keys=True, allow_nan=allow_nan) + "\n")
    os.replace(tmp, path)
