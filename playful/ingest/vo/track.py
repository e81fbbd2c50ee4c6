"""The VO's output: every tracked frame's pose, validity, quality and segment (:class:`VOTrack`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from playful.ingest.vo.frames import Frame
from playful.ingest.vo.lens import LensFit

__all__ = ["VOTrack", "track_of"]


@dataclass
class VOTrack:
    """Poses of every tracked frame."""

    times: np.ndarray     # (N,) s
    T_wc: np.ndarray      # (N, 4, 4), identity where invalid
    valid: np.ndarray     # (N,) bool
    quality: np.ndarray   # (N,) inlier ratio, NaN where invalid
    segment: np.ndarray   # (N,) int: map id; poses of different segments are not comparable
    imu: bool = False
    lens: LensFit | None = None  # how well the camera model fits the tracked points (``lens``)

    def at(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(T_wc, valid, quality, segment) at kept-frame ``times`` (each a tracked frame's time).

        Poses of different segments are not comparable: an action must not span two
        (``actions.compute_actions`` takes the segments). ``segment`` numbers the segments
        of these frames 0, 1, ... in time order; -1 where invalid.
        """
        times = np.asarray(times, dtype=np.float64)
        M = len(times)
        T = np.tile(np.eye(4), (M, 1, 1))
        valid = np.zeros(M, dtype=bool)
        quality = np.full(M, np.nan)
        segment = np.full(M, -1, dtype=np.int64)
        if not len(self.times):
            return T, valid, quality, segment
        k = np.clip(np.searchsorted(self.times, times - 1e-6), 0, len(self.times) - 1)
        hit = np.abs(self.times[k] - times) <= 1e-6
        valid = hit & self.valid[k]
        T[valid] = self.T_wc[k[valid]]
        quality[valid] = self.quality[k[valid]]
        segment[valid] = np.unique(self.segment[k[valid]], return_inverse=True)[1]  # ids grow with time
        return T, valid, quality, segment


def track_of(frames: Sequence[Frame], imu: bool, lens: LensFit | None) -> VOTrack:
    """The track of finished ``frames``."""
    n = len(frames)
    T = np.tile(np.eye(4), (n, 1, 1))
    valid = np.zeros(n, bool)
    quality = np.full(n, np.nan)
    for i, fr in enumerate(frames):
        if fr.valid:
            T[i, :3, :3], T[i, :3, 3] = fr.R, fr.C
            valid[i], quality[i] = True, fr.quality
    return VOTrack(np.array([f.time for f in frames]), T, valid, quality,
                   np.array([f.segment for f in frames], dtype=np.int64), imu, lens)
