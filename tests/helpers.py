"""Plain helpers shared by tests of several stages."""

from __future__ import annotations

import numpy as np

from playful.geometry import pose_from_tq


def read_tum(path) -> tuple[np.ndarray, np.ndarray]:
    """(times, T_wc) of a TUM file, read independently of the ingest readers under test."""
    rows = np.loadtxt(path, comments="#")
    return rows[:, 0], pose_from_tq(rows[:, 1:4], rows[:, 4:8])
