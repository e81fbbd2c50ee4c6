"""Pose sources for a recording: find a sidecar trajectory, give each kept frame its pose.

Sidecar names, looked up next to the *first chapter* (``GX010001.MP4``), case-
insensitively, first match wins (``<stem>`` is the first chapter's stem)::

    <stem>.tum  <stem>.tum.txt  <stem>_trajectory.txt             -> tum
    <stem>.kitti.txt  <stem>_poses.txt                            -> kitti
    <stem>/images.txt  <stem>/sparse/0/images.txt                 -> colmap
    <stem>/camera_trajectory.csv                                  -> umi
    images.txt  sparse/0/images.txt                               -> colmap (whole folder)
    camera_trajectory.csv                                         -> umi (whole folder)

Names with the stem come first because a folder-level file is shared by every
video in that folder. Timed trajectories (TUM, UMI) are interpolated to frame
times, linearly in position and by SLERP in rotation, between the two valid samples
around each frame. A frame gets ``valid=False`` (it is kept, never dropped, and
its pose is identity) when it lies outside the samples' time range, when a lost or
NaN row lies between those samples, or when they are more than ``GAP_FACTOR``
times the median sample spacing apart. Frame-indexed trajectories (KITTI, COLMAP)
give each frame the pose of its own decoded-frame number, or none.

``--poses`` choices live in ``POSE_SOURCES``: auto (a sidecar if there is one, else
vo), sidecar, none, vo (monocular visual odometry, ``playful.ingest.vo``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from playful.geometry import pose_from_tq, pose_to_tq, quat_slerp
from playful.ingest.trajectories import Trajectory, read_trajectory

log = logging.getLogger(__name__)

__all__ = ["SIDECAR_NAMES", "GAP_FACTOR", "SNAP_S", "FramePoses", "PoseSource", "PoseSourceUnavailable",
           "POSE_SOURCES", "SidecarPoses", "VOPoses", "find_sidecar", "poses_at", "no_poses", "resolve_pose_source",
           "poses_for"]

# (path relative to the first chapter's folder, format), in order of precedence.
SIDECAR_NAMES: tuple[tuple[str, str], ...] = (
    ("{stem}.tum", "tum"),
    ("{stem}.tum.txt", "tum"),
    ("{stem}_trajectory.txt", "tum"),
    ("{stem}.kitti.txt", "kitti"),
    ("{stem}_poses.txt", "kitti"),
    ("{stem}/images.txt", "colmap"),
    ("{stem}/sparse/0/images.txt", "colmap"),
    ("{stem}/camera_trajectory.csv", "umi"),
    ("images.txt", "colmap"),
    ("sparse/0/images.txt", "colmap"),
    ("camera_trajectory.csv", "umi"),
)

# Two valid samples further apart than this many median spacings are a tracking gap.
GAP_FACTOR = 5.0
# A frame this close (seconds) to a valid sample takes that sample's pose even when the
# interval beyond it is broken; covers timestamps printed with finite decimals.
SNAP_S = 1e-6


@dataclass(frozen=True)
class FramePoses:
    T_wc: np.ndarray     # (M, 4, 4) camera-to-world; identity where invalid
    valid: np.ndarray    # (M,) bool
    source: str          # "sidecar:tum" etc., "vo", "vo+imu", or "none"
    quality: np.ndarray | None = None  # (M,) VO inlier ratio, NaN where invalid; None for other sources
    segment: np.ndarray | None = None  # (M,) VO map segment, -1 where invalid: poses of two are not comparable
    warning: str | None = None  # VO: why these poses are doubtful (a lens that does not fit), else None


def _child(folder: Path, name: str, listings: dict[Path, dict[str, list[str]]]) -> Path | None:
    """``folder/name`` matched case-insensitively (an exact-case match preferred)."""
    if folder not in listings:
        try:
            entries = sorted(p.name for p in folder.iterdir())
        except OSError:
            entries = []
        by_lower: dict[str, list[str]] = {}
        for entry in entries:
            by_lower.setdefault(entry.lower(), []).append(entry)
        listings[folder] = by_lower
    matches = listings[folder].get(name.lower(), [])
    if not matches:
        return None
    return folder / (name if name in matches else matches[0])


def _lookup(folder: Path, relative: str, listings: dict) -> Path | None:
    path = folder
    for part in relative.split("/"):
        path = _child(path, part, listings)
        if path is None:
            return None
    return path if path.is_file() else None


def find_sidecar(video_paths: Sequence[Path]) -> tuple[Path, str] | None:
    """(path, format) of the first ``SIDECAR_NAMES`` entry next to the first chapter, or None."""
    if not video_paths:
        raise ValueError("find_sidecar needs at least one video path")
    first = Path(video_paths[0])
    listings: dict = {}
    found = [(p, fmt) for rel, fmt in SIDECAR_NAMES
             if (p := _lookup(first.parent, rel.format(stem=first.stem), listings)) is not None]
    if not found:
        return None
    if len(found) > 1:
        log.warning("%s: using sidecar %s (%s); ignoring %s", first, found[0][0], found[0][1],
                    ", ".join(str(p) for p, _ in found[1:]))
    return found[0]


def no_poses(count: int) -> FramePoses:
    """Every frame without a pose."""
    return FramePoses(np.tile(np.eye(4), (count, 1, 1)), np.zeros(count, dtype=bool), "none")


def _median_spacing(t_valid: np.ndarray, rows: np.ndarray) -> float:
    step = np.diff(t_valid)
    adjacent = step[np.diff(rows) == 1]  # spacing between neighbouring rows, not across lost stretches
    return float(np.median(adjacent if adjacent.size else step))


def _interpolate(traj: Trajectory, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, 4, 4), (M,) for a timed trajectory at ``times`` (seconds)."""
    rows = np.flatnonzero(traj.valid)
    M = len(times)
    T = np.tile(np.eye(4), (M, 1, 1))
    if rows.size == 0:
        return T, np.zeros(M, dtype=bool)
    tv = traj.times[rows]
    pos, quat = pose_to_tq(traj.T_wc[rows])
    if rows.size == 1:
        near = np.abs(times - tv[0]) <= SNAP_S
        T[near] = traj.T_wc[rows[0]]
        return T, near
    # k: the valid sample at or before each time; the interval is [k, k + 1].
    k = np.clip(np.searchsorted(tv, times, side="right") - 1, 0, rows.size - 2)
    t0, t1 = tv[k], tv[k + 1]
    inside = (times >= t0 - SNAP_S) & (times <= t1 + SNAP_S)
    intact = (rows[k + 1] - rows[k] == 1) & (t1 - t0 <= GAP_FACTOR * _median_spacing(tv, rows))
    lerp = inside & intact
    u = np.clip((times - t0) / (t1 - t0), 0.0, 1.0)[lerp]
    a, b = k[lerp], k[lerp] + 1
    T[lerp] = pose_from_tq(pos[a] + u[:, None] * (pos[b] - pos[a]), quat_slerp(quat[a], quat[b], u))
    # A broken interval still has exact poses at its valid ends.
    at0 = inside & ~intact & (np.abs(times - t0) <= SNAP_S)
    at1 = inside & ~intact & ~at0 & (np.abs(times - t1) <= SNAP_S)
    T[at0] = traj.T_wc[rows[k[at0]]]
    T[at1] = traj.T_wc[rows[k[at1] + 1]]
    return T, lerp | at0 | at1


def _by_frame(traj: Trajectory, source_indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, 4, 4), (M,) for a frame-indexed trajectory: the row of each frame number, if any."""
    M = len(source_indices)
    T = np.tile(np.eye(4), (M, 1, 1))
    if len(traj.frame_indices) == 0:
        return T, np.zeros(M, dtype=bool)
    order = np.argsort(traj.frame_indices, kind="stable")
    sorted_frames = traj.frame_indices[order]
    at = np.clip(np.searchsorted(sorted_frames, source_indices), 0, len(order) - 1)
    row = order[at]
    valid = (sorted_frames[at] == source_indices) & traj.valid[row]
    T[valid] = traj.T_wc[row[valid]]
    return T, valid


def poses_at(traj: Trajectory, *, times: np.ndarray, source_indices: np.ndarray) -> FramePoses:
    """Pose of each kept frame, from its time (TUM, UMI) or its decoded-frame number (KITTI, COLMAP).

    ``times``: (M,) seconds from the recording start; ``source_indices``: (M,) frame
    numbers in the whole recording.
    """
    times = np.asarray(times, dtype=np.float64)
    source_indices = np.asarray(source_indices, dtype=np.int64)
    if times.ndim != 1 or times.shape != source_indices.shape:
        raise ValueError(f"times {times.shape} and source_indices {source_indices.shape} "
                         "must be 1-D and of equal length")
    if traj.times is not None:
        T, valid = _interpolate(traj, times)
    elif traj.frame_indices is not None:
        T, valid = _by_frame(traj, source_indices)
    else:
        raise ValueError(f"{traj.source}: trajectory has neither times nor frame indices")
    log.info("%s: %d of %d frames have a pose", traj.source, int(valid.sum()), len(valid))
    return FramePoses(T, valid, f"sidecar:{traj.format}")


class PoseSourceUnavailable(NotImplementedError, ValueError):
    """A ``--poses`` choice that exists but cannot run yet (callers may catch either base)."""


@dataclass(frozen=True)
class PoseSource:
    """What gives a recording its poses; ``label`` is what the catalog records."""

    kind: str                 # "sidecar" | "vo" | "none"
    path: Path | None = None  # the sidecar file
    format: str | None = None  # its TRAJECTORY_FORMATS name

    @property
    def label(self) -> str:
        return f"sidecar:{self.format}" if self.kind == "sidecar" else self.kind


def _auto(video_paths: Sequence[Path]) -> PoseSource:
    found = find_sidecar(video_paths)
    return PoseSource("sidecar", *found) if found else PoseSource("vo")


def _sidecar(video_paths: Sequence[Path]) -> PoseSource:
    found = find_sidecar(video_paths)
    if found is None:
        first = Path(video_paths[0])
        names = ", ".join(rel.format(stem=first.stem) for rel, _ in SIDECAR_NAMES)
        raise ValueError(f"--poses sidecar: no trajectory file next to {first} (looked for {names})")
    return PoseSource("sidecar", *found)


def _none(video_paths: Sequence[Path]) -> PoseSource:
    return PoseSource("none")


def _vo(video_paths: Sequence[Path]) -> PoseSource:
    return PoseSource("vo")


POSE_SOURCES: dict[str, Callable[[Sequence[Path]], PoseSource]] = {
    "auto": _auto,
    "sidecar": _sidecar,
    "none": _none,
    "vo": _vo,
}


def resolve_pose_source(name: str, video_paths: Sequence[Path]) -> PoseSource:
    """The pose source that ``--poses name`` picks for the recording made of ``video_paths``."""
    choose = POSE_SOURCES.get(name)
    if choose is None:
        raise ValueError(f"unknown pose source {name!r}; valid: {', '.join(POSE_SOURCES)}")
    source = choose(video_paths)
    log.info("%s: pose source %s%s", Path(video_paths[0]) if video_paths else "?", source.label,
             f" ({source.path})" if source.path else "")
    return source


@dataclass(frozen=True)
class SidecarPoses:
    """A recording's sidecar, already read: ``at`` poses its kept frames."""

    source: PoseSource
    trajectory: Trajectory

    def at(self, *, times: np.ndarray, source_indices: np.ndarray) -> FramePoses:
        return poses_at(self.trajectory, times=times, source_indices=source_indices)


@dataclass(frozen=True)
class VOPoses:
    """Poses from visual odometry (``playful.ingest.vo``), run by the pipeline while decoding."""

    source: PoseSource


def poses_for(name: str, video_paths: Sequence[Path]) -> SidecarPoses | VOPoses | None:
    """Resolve ``--poses name`` and read its sidecar now, so a bad file fails before decoding.

    None when the recording gets no poses (``none``); VOPoses for ``vo`` (and
    ``auto`` without a sidecar); raises TrajectoryError for a malformed sidecar.
    """
    source = resolve_pose_source(name, video_paths)
    if source.kind == "none":
        return None
    if source.kind == "vo":
        return VOPoses(source)
    return SidecarPoses(source, read_trajectory(source.path, source.format))
