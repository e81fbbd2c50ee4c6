"""The scale a new map starts at: monocular VO knows it only from the maps before.

A map's baseline is unknown; the recording's first map sets the unit. A later one, after
a lost map or a failure (actions are normalised per recording, so segments should agree
in scale), takes it from what the last map left: its landmarks seen again (median depth
ratio from the shared first view), else two weak priors split in the middle, the recent
speed over the time the camera moved and the scene's typical distance.
"""

from __future__ import annotations

import logging

import numpy as np

from playful.ingest.vo.frames import Frame

log = logging.getLogger("playful.ingest.vo")

__all__ = ["ScalePrior"]


class ScalePrior:
    """Speeds and depths of the current map, and what the last one left for the next."""

    def __init__(self) -> None:
        self.speeds: list[float] = []  # |dC| / dt of the valid steps of the current segment (the latest 200)
        self.last_speed = 1.0          # a typical speed of the segment before, in the recording's unit
        self.depth: float | None = None  # the current map's median landmark distance at the latest frame
        self.old_landmarks: dict[int, np.ndarray] = {}  # of the map a new one replaces ...
        self.old_depth: float | None = None  # ... and its depth

    def record(self, a: Frame, b: Frame) -> None:
        """The speed of the step from ``a`` to ``b``, where both are posed."""
        dt = b.time - a.time
        if dt > 0 and a.valid and b.valid:
            v = float(np.linalg.norm(b.C - a.C)) / dt
            if v > 0:
                self.speeds.append(v)
                self.speeds = self.speeds[-200:]

    def speed_guess(self) -> float:
        """A typical moving speed of this segment, for the baseline of a new map."""
        v = np.asarray(self.speeds[-100:])
        v = v[v > 0]
        return float(np.percentile(v, 75)) if len(v) else self.last_speed

    def map_lost(self, landmarks: dict[int, np.ndarray]) -> None:
        """The map of ``landmarks`` is replaced within its segment."""
        if self.speeds:
            self.last_speed = self.speed_guess()
        self.remember(landmarks)

    def segment_ended(self) -> None:
        if self.speeds:
            self.last_speed = self.speed_guess()
        self.speeds = []

    def remember(self, landmarks: dict[int, np.ndarray]) -> None:
        """Keep ``landmarks`` and the current depth to scale the next map by."""
        self.old_landmarks, self.old_depth = landmarks, self.depth

    def factor(self, ids: np.ndarray, X: np.ndarray, C1: np.ndarray, min_shared: int) -> float | None:
        """The factor that brings a new map (landmarks ``X`` of tracks ``ids``, first view at ``C1``) to
        the remembered one's scale; None where nothing is remembered (then the speed guess stands).
        Forgets what it remembered."""
        old, depth = self.old_landmarks, self.old_depth
        self.old_landmarks, self.old_depth = {}, None
        shared = [(old[int(i)], X[j]) for j, i in enumerate(ids) if int(i) in old]
        new_d = np.linalg.norm(X - C1, axis=1)
        if len(shared) >= min_shared:
            r = [np.linalg.norm(a - C1) / max(np.linalg.norm(b - C1), 1e-12) for a, b in shared]
            log.debug("new map scaled by %.3g from %d landmarks of the lost one", np.median(r), len(shared))
            return float(np.median(r))
        if depth is not None and len(new_d):
            # two weak priors: the speed before (the baseline already assumed it) and the distance of
            # the scene; a room has near and far parts, walking speed changes: split the difference
            f = float(np.sqrt(depth / max(np.median(new_d), 1e-12)))
            log.debug("new map scaled by %.3g (geometric mean of the speed and distance priors)", f)
            return f
        return None
