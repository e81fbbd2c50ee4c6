"""Gripper state per kept frame, from a ``<stem>.gripper.csv`` sidecar when one exists.

The file (as ``play synth`` writes it) has a header ``t,gripper`` and one row
per video frame: time in seconds from the recording start, finger opening from
0 (closed) to 1 (open). Values are interpolated linearly to the kept frames'
times; frames outside the file's time range get NaN (stored as null).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

SUFFIX = ".gripper.csv"


def gripper_sidecar(paths: Sequence[Path]) -> Path | None:
    first = Path(paths[0])
    for candidate in first.parent.iterdir():
        if candidate.name.lower() == (first.stem + SUFFIX).lower():
            return candidate
    return None


def read_gripper(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(times, openings) from a gripper CSV; ValueError naming the file when malformed."""
    try:
        rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as err:
        raise ValueError(f"{path}: malformed gripper file ({err})") from err
    if rows.shape[1] != 2 or len(rows) == 0:
        raise ValueError(f"{path}: expected rows 't,gripper', got {rows.shape[1]} columns")
    t, g = rows[:, 0], rows[:, 1]
    if not np.all(np.isfinite(rows)) or np.any(np.diff(t) <= 0):
        raise ValueError(f"{path}: times must be finite and increasing, openings finite")
    return t, g


def gripper_at(paths: Sequence[Path], times: np.ndarray) -> np.ndarray | None:
    """(M,) openings at ``times``, NaN outside the file's range; None without a sidecar."""
    path = gripper_sidecar(paths)
    if path is None:
        return None
    t, g = read_gripper(path)
    out = np.interp(times, t, g)
    out[(times < t[0] - 1e-6) | (times > t[-1] + 1e-6)] = np.nan
    return out
