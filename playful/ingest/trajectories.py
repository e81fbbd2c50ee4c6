"""Sidecar trajectory files (TUM, KITTI, COLMAP images.txt, UMI camera_trajectory.csv) -> Trajectory.

Every reader returns camera-to-world poses ``T_wc`` in the OpenCV camera frame
(x right, y down, z forward), whatever the file stores. Bad files raise
:class:`TrajectoryError` naming the file, the line and the problem.

Rows whose pose holds NaN (or inf) are kept as *invalid* rows, not errors, so a
tracker that writes NaN while lost still gives the rest of its track; a file in
which no row is valid is an error. Quaternions must have norm 1 within
``QUAT_NORM_TOL`` (then they are renormalised); KITTI rotations must be
orthonormal within ``ORTHO_TOL`` (then they are projected onto SO(3)).

Use :func:`read_trajectory` with a name from ``TRAJECTORY_FORMATS``.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from playful.geometry import invert_pose, pose_from_rt, pose_from_tq, wxyz_to_xyzw

log = logging.getLogger(__name__)

__all__ = ["Trajectory", "TrajectoryError", "TRAJECTORY_FORMATS", "read_trajectory",
           "read_tum", "read_kitti", "read_colmap", "read_umi", "frame_index_from_name"]

# Files print 6 to 12 decimals: a norm off by more than this is a broken writer, not rounding.
QUAT_NORM_TOL = 1e-3
ORTHO_TOL = 1e-3

# The header of UMI's ORB-SLAM3 export (``gopro_slam --output_trajectory_csv``).
UMI_COLUMNS = ("frame_idx", "timestamp", "state", "is_lost", "is_keyframe",
               "x", "y", "z", "q_x", "q_y", "q_z", "q_w")
_BOOL = {"true": True, "false": False, "1": True, "0": False}

# COLMAP image names: the trailing integer of the stem is the video frame index.
_TRAILING_INT = re.compile(r"(\d+)$")


class TrajectoryError(ValueError):
    """A sidecar trajectory file that cannot be read; the message names the file and line."""


@dataclass(frozen=True)
class Trajectory:
    source: str                 # file path as text, for messages
    format: str                 # "tum" | "kitti" | "colmap" | "umi"
    T_wc: np.ndarray            # (N, 4, 4) camera-to-world, OpenCV camera frame; identity where invalid
    valid: np.ndarray           # (N,) bool
    times: np.ndarray | None    # (N,) float64 seconds, timed formats (TUM, UMI)
    frame_indices: np.ndarray | None  # (N,) int64 video frame of each row (KITTI, COLMAP)
    image_names: tuple[str, ...] | None  # COLMAP only

    def __len__(self) -> int:
        return len(self.valid)


def _fail(path: Path, line: int | None, what: str) -> TrajectoryError:
    where = f"{path}:{line}" if line is not None else str(path)
    return TrajectoryError(f"{where}: {what}")


def _lines(path: Path) -> Iterator[tuple[int, str]]:
    """(1-based line number, stripped text) of every line, comments included."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise _fail(path, None, f"not a UTF-8 text file ({err})") from None
    for number, line in enumerate(text.splitlines(), start=1):
        yield number, line.strip()


def _data_lines(path: Path) -> Iterator[tuple[int, str]]:
    """Non-empty lines that are not ``#`` comments."""
    return ((n, s) for n, s in _lines(path) if s and not s.startswith("#"))


def _floats(path: Path, line: int, tokens: list[str], count: int, layout: str) -> list[float]:
    if len(tokens) != count:
        raise _fail(path, line, f"expected {count} values ({layout}), found {len(tokens)}")
    try:
        return [float(tok) for tok in tokens]
    except ValueError:
        bad = next(tok for tok in tokens if not _is_float(tok))
        raise _fail(path, line, f"{bad!r} is not a number ({layout})") from None


def _is_float(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _finite_rows(values: np.ndarray) -> np.ndarray:
    return np.all(np.isfinite(values), axis=1)


def _checked_quats(path: Path, lines: np.ndarray, q: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(N, 4) xyzw; identity on invalid rows; error on the first valid row far from unit norm."""
    q = np.where(valid[:, None], q, [0.0, 0.0, 0.0, 1.0])
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > QUAT_NORM_TOL)
    if bad.size:
        i = bad[0]
        raise _fail(path, int(lines[i]), f"quaternion norm {norm[i]:.6g} is not 1 (tolerance {QUAT_NORM_TOL})")
    return q / norm[:, None]


def _check_times(path: Path, lines: np.ndarray, times: np.ndarray, rows: np.ndarray) -> None:
    """Times of ``rows`` (indices) must be finite and strictly increasing."""
    t = times[rows]
    nonfinite = np.flatnonzero(~np.isfinite(t))
    if nonfinite.size:
        raise _fail(path, int(lines[rows[nonfinite[0]]]), f"timestamp {t[nonfinite[0]]} is not a finite number")
    step = np.diff(t)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        i = bad[0]
        kind = "duplicate timestamp" if step[i] == 0 else "timestamps not sorted"
        raise _fail(path, int(lines[rows[i + 1]]), f"{kind}: {t[i + 1]!r} after {t[i]!r}")


def _finish(path: Path, fmt: str, T_wc: np.ndarray, valid: np.ndarray, **fields) -> Trajectory:
    if len(valid) == 0:
        raise _fail(path, None, f"empty {fmt} trajectory: no pose rows")
    if not valid.any():
        raise _fail(path, None, f"no valid pose in {len(valid)} rows (every pose is NaN or lost)")
    T_wc = np.where(valid[:, None, None], T_wc, np.eye(4))
    log.debug("%s: %d %s poses, %d valid", path, len(valid), fmt, int(valid.sum()))
    fields = {"times": None, "frame_indices": None, "image_names": None} | fields
    return Trajectory(str(path), fmt, T_wc, valid.copy(), **fields)


def read_tum(path: Path) -> Trajectory:
    """TUM RGB-D: ``t tx ty tz qx qy qz qw`` per line, camera-to-world, quaternion scalar-last."""
    path = Path(path)
    lines, rows = [], []
    for number, text in _data_lines(path):
        rows.append(_floats(path, number, text.split(), 8, "t tx ty tz qx qy qz qw"))
        lines.append(number)
    data = np.asarray(rows, dtype=np.float64).reshape(-1, 8)
    lines = np.asarray(lines)
    valid = _finite_rows(data[:, 1:])
    _check_times(path, lines, data[:, 0], np.arange(len(data)))
    q = _checked_quats(path, lines, data[:, 4:8], valid)
    T_wc = pose_from_tq(np.where(valid[:, None], data[:, 1:4], 0.0), q)
    return _finish(path, "tum", T_wc, valid, times=data[:, 0].copy())


def _project_rotations(path: Path, lines: np.ndarray, R: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Nearest rotation (SVD) to each valid R; error if one is far from orthonormal or a reflection."""
    R = np.where(valid[:, None, None], R, np.eye(3))
    err = np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.flatnonzero((err > ORTHO_TOL) | (det <= 0))
    if bad.size:
        i = bad[0]
        raise _fail(path, int(lines[i]), f"rotation is not orthonormal (|R R^T - I| = {err[i]:.3g}, "
                                         f"det = {det[i]:.3g})")
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def read_kitti(path: Path) -> Trajectory:
    """KITTI odometry poses: 12 numbers per line, row-major 3x4 ``[R|t]``, camera-to-world.

    The world is the first camera's frame; row i belongs to video frame i.
    """
    path = Path(path)
    lines, rows = [], []
    for number, text in _data_lines(path):
        rows.append(_floats(path, number, text.split(), 12, "row-major 3x4 [R|t]"))
        lines.append(number)
    data = np.asarray(rows, dtype=np.float64).reshape(-1, 3, 4)
    lines = np.asarray(lines)
    valid = _finite_rows(data.reshape(-1, 12))
    R = _project_rotations(path, lines, data[:, :, :3], valid)
    T_wc = pose_from_rt(R, np.where(valid[:, None], data[:, :, 3], 0.0))
    return _finish(path, "kitti", T_wc, valid, frame_indices=np.arange(len(data), dtype=np.int64))


def frame_index_from_name(name: str) -> int | None:
    """Video frame index of a COLMAP image name: the trailing integer of its stem.

    ``frame_000123.jpg`` -> 123, ``GX010001_000123.png`` -> 123, ``sub/000007.jpg`` -> 7.
    Indices are 0-based frames of the whole recording (ffmpeg's ``%06d`` starts at 1
    unless given ``-start_number 0``). ``None`` when the stem does not end in digits.
    """
    match = _TRAILING_INT.search(Path(name).stem)
    return int(match.group(1)) if match else None


def _colmap_records(path: Path) -> Iterator[tuple[int, list[str]]]:
    """(line, tokens) of each image line; the POINTS2D line after it is skipped (it may be empty)."""
    lines = [(n, s) for n, s in _lines(path) if not s.startswith("#")]
    i = 0
    while i < len(lines):
        number, text = lines[i]
        if not text:  # blank lines between records or at the end
            i += 1
            continue
        yield number, text.split()
        if i + 1 < len(lines) and len(lines[i + 1][1].split()) % 3:
            raise _fail(path, lines[i + 1][0], "expected a POINTS2D line (X Y POINT3D_ID triples) "
                                               "after the image line")
        i += 2


def _colmap_row(path: Path, number: int, tokens: list[str]) -> tuple[list[float], str, int]:
    layout = "IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME"
    if len(tokens) < 10:
        raise _fail(path, number, f"expected 10 fields ({layout}), found {len(tokens)}")
    values = _floats(path, number, tokens[1:8], 7, layout)
    name = " ".join(tokens[9:])  # a name may contain spaces
    frame = frame_index_from_name(name)
    if frame is None:
        raise _fail(path, number, f"image name {name!r} has no trailing frame number "
                                  "(expected e.g. frame_000123.jpg)")
    return values, name, frame


def read_colmap(path: Path) -> Trajectory:
    """COLMAP ``images.txt``: ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` + a POINTS2D line.

    COLMAP stores the *world-to-camera* pose (x_cam = R x_world + t) with the
    quaternion scalar-first. We reorder to xyzw and invert the pose: the camera
    centre is ``c = -R^T t`` (``invert_pose``); t itself is not the camera position,
    so differencing it would give wrong actions. Rows are matched to video frames by
    :func:`frame_index_from_name`; COLMAP's camera frame is already OpenCV's.
    """
    path = Path(path)
    lines, values, names, frames = [], [], [], {}
    for number, tokens in _colmap_records(path):
        row, name, frame = _colmap_row(path, number, tokens)
        if frame in frames:
            raise _fail(path, number, f"image {name!r} is frame {frame}, already given on line {frames[frame]}")
        frames[frame] = number
        lines.append(number)
        values.append(row)
        names.append(name)
    data = np.asarray(values, dtype=np.float64).reshape(-1, 7)
    lines = np.asarray(lines)
    valid = _finite_rows(data)
    q_xyzw = _checked_quats(path, lines, wxyz_to_xyzw(data[:, 0:4]), valid)
    T_cw = pose_from_tq(np.where(valid[:, None], data[:, 4:7], 0.0), q_xyzw)
    return _finish(path, "colmap", invert_pose(T_cw), valid,
                   frame_indices=np.asarray(list(frames), dtype=np.int64), image_names=tuple(names))


def _umi_header(path: Path, lines: Iterator[tuple[int, str]]) -> list[str]:
    first = next(lines, None)
    if first is None:
        raise _fail(path, None, "empty umi trajectory: no header and no pose rows")
    header = [h.strip() for h in first[1].split(",")]
    missing = [c for c in UMI_COLUMNS if c not in header]
    if missing:
        raise _fail(path, first[0], f"header lacks column(s) {', '.join(missing)}; "
                                    f"expected {','.join(UMI_COLUMNS)}")
    return header


def _umi_row(path: Path, number: int, fields: list[str], header: list[str]) -> tuple[bool, list[float]]:
    if len(fields) != len(header):
        raise _fail(path, number, f"expected {len(header)} comma-separated fields, found {len(fields)}")
    row = dict(zip(header, (f.strip() for f in fields)))
    lost = _BOOL.get(row["is_lost"].lower())
    if lost is None:
        raise _fail(path, number, f"is_lost {row['is_lost']!r} is not true/false")
    names = ("timestamp", "x", "y", "z", "q_x", "q_y", "q_z", "q_w")
    return lost, _floats(path, number, [row[c] for c in names], len(names), ",".join(names))


def read_umi(path: Path) -> Trajectory:
    """UMI ``camera_trajectory.csv`` (its ORB-SLAM3 export), header ``UMI_COLUMNS``.

    ``timestamp`` is seconds from the start of the video; ``x,y,z,q_x,q_y,q_z,q_w``
    is ``T_wc`` of the camera (optical, OpenCV frame: UMI takes column 2 as the
    forward axis) in the SLAM map frame, quaternion scalar-last. Rows with
    ``is_lost`` true are invalid and are not checked: ORB-SLAM3 writes zeros there
    (even a zero quaternion, and sometimes timestamp 0), so only the times of
    tracked rows must increase.
    """
    path = Path(path)
    lines_iter = _data_lines(path)
    header = _umi_header(path, lines_iter)
    lines, lost, rows = [], [], []
    for number, text in lines_iter:
        is_lost, values = _umi_row(path, number, text.split(","), header)
        lines.append(number)
        lost.append(is_lost)
        rows.append(values)
    data = np.asarray(rows, dtype=np.float64).reshape(-1, 8)
    lines, lost = np.asarray(lines), np.asarray(lost, dtype=bool)
    valid = ~lost & _finite_rows(data[:, 1:])
    _check_times(path, lines, data[:, 0], np.flatnonzero(~lost))
    q = _checked_quats(path, lines, data[:, 4:8], valid)
    T_wc = pose_from_tq(np.where(valid[:, None], data[:, 1:4], 0.0), q)
    return _finish(path, "umi", T_wc, valid, times=data[:, 0].copy())


TRAJECTORY_FORMATS: dict[str, Callable[[Path], Trajectory]] = {
    "tum": read_tum,
    "kitti": read_kitti,
    "colmap": read_colmap,
    "umi": read_umi,
}


def read_trajectory(path: Path, format: str) -> Trajectory:
    """Read ``path`` with the reader registered as ``format``."""
    reader = TRAJECTORY_FORMATS.get(format)
    if reader is None:
        raise ValueError(f"unknown trajectory format {format!r}; valid: {', '.join(TRAJECTORY_FORMATS)}")
    return reader(Path(path))
