"""The records the VO's parts pass around: an observation, a tracked frame, a landmark's anchor, the state.

A :class:`Frame` lives for the whole recording (its pose is the output), but its
tracks only as long as something may still read them: :func:`frozen_before` says
how far that is, so that memory grows by the poses alone.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

import numpy as np

__all__ = ["Anchor", "Frame", "Observation", "Parallax", "State", "common", "frozen_before"]


class State(Enum):
    """Where an odometry's life cycle is: what it does with the next frame that has enough tracks."""

    LOST = "lost"                  # nothing to pose against: the frame becomes a first view. At the start, after
                                   # a failure (a new segment), after an initialisation gave up with no frame to
                                   # go on from
    INITIALISING = "initialising"  # a first view waits for a second with parallax enough to start a map
    TRACKING = "tracking"          # the frame is posed on the map's landmarks
    RELOCALISING = "relocalising"  # the map ran out of landmarks (IMU rotations): a new one starts from the last
                                   # posed frame, in the same segment, as an initialisation does


@dataclass(frozen=True)
class Observation:
    """One tracked frame, as ``observe`` hands it to ``add_observation``."""

    time: float
    ids: np.ndarray                # (n,) track ids
    xn: np.ndarray                 # (n, 2) normalised image points
    normals: np.ndarray | None     # (n, 2) edge normals, normalised, zero off edges (no IMU)
    R_imu: np.ndarray | None       # camera-to-world from the IMU, relative to the first frame's


class Parallax(NamedTuple):
    """A waiting frame's rotation-compensated parallax to the first view of the map it waits for."""

    first: Frame       # that first view
    px: float          # median parallax, pixels


@dataclass(slots=True, eq=False)  # one per tracked frame, for the whole recording; equal only to itself
class Frame:
    time: float
    ids: np.ndarray | None           # (n,) track ids; None once no part reads them again
    xn: np.ndarray | None            # (n, 2) normalised image points; None with the ids
    R_imu: np.ndarray | None         # camera-to-world from the IMU (relative to the first frame)
    R: np.ndarray | None = None      # estimated camera-to-world
    C: np.ndarray | None = None      # camera centre
    valid: bool = False
    quality: float = float("nan")
    segment: int = 0
    R_rel: np.ndarray | None = None  # a waiting frame's rotation from the first view, where one explains its motion
    par: Parallax | None = None      # a waiting frame's parallax to the first view (IMU rotations)
    index: int = -1                  # position in the odometry's ``frames``
    normals: np.ndarray | None = None  # (n, 2) edge normals in normalised coordinates, zero off edges (no IMU)


@dataclass
class Anchor:
    """A track's first keyframe observation, which its landmark is triangulated from."""

    xn: np.ndarray  # (2,) normalised observation
    R: np.ndarray   # that keyframe's pose (the same arrays: an adjustment in place moves the anchor too)
    C: np.ndarray
    angle: float = 0.0  # triangulation angle of the current landmark, degrees


def common(a: Frame, b: Frame) -> tuple[np.ndarray, np.ndarray]:
    """Indices into ``a`` and ``b`` of the tracks both see."""
    _, ia, ib = np.intersect1d(a.ids, b.ids, assume_unique=True, return_indices=True)
    return ia, ib


def frozen_before(frames: Sequence[Frame], since: int, held: Iterable[Frame | None], margin: int) -> int:
    """Frames before this index can no longer change, and the odometry reads only their ``valid``
    and ``segment`` again; never less than ``since`` (the bound before).

    It changes or reads the poses and tracks of the ``held`` frames (the first view and waiting
    frames of an initialisation, the last keyframe), of the latest valid frame, and of up to
    ``margin`` frames before a new map's first view (which is one of those or a later frame).
    The latest valid frame is looked for among the last ``4 margin`` frames only: a long failure
    would make the scan, at every frame, quadratic in its length, and nothing freezes until
    frames are valid again."""
    n = len(frames)
    bound = min([n] + [f.index for f in held if f is not None])
    j, stop = n - 1, max(since, n - 1 - 4 * margin)
    while j >= stop and not frames[j].valid:
        j -= 1
    if j < stop:
        return since
    return max(since, min(bound, j) - margin - 1)
