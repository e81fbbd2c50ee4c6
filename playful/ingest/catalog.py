"""The frame catalog on disk: layout, Arrow schemas, atomic writers and readers.

Layout of a catalog folder (format version ``FORMAT_VERSION``, see FORMAT.md)::

    catalog/
      catalog.json                   format name and version, catalog-wide settings
      recordings.parquet             one row per recording (RECORDING_SCHEMA)
      frames/<recording_id>.parquet  one row per kept frame (FRAME_SCHEMA)
      state/<recording_id>.json      the recording's row, written last: marks it complete
      catalog.lock                   the writers' lock (see lock.py); holds the writer's pid

``recordings.parquet`` is rebuilt from ``state/`` at the end of every run, so a
run killed at any moment leaves complete recordings complete and the rest
absent; a re-run then yields exactly what an uninterrupted run yields.
Every file is written under a temporary name, ``<name>.partial-<pid>`` of the
process writing it, and renamed; a run removes only the temporary files of
processes that are gone.
"""

from __future__ import annotations

import json
import logging
import os
import re
import time
from collections.abc import Iterable
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from playful.atomic import PARTIAL, partial
from playful.ingest.lock import process_alive

log = logging.getLogger(__name__)

FORMAT = "playful-catalog"
FORMAT_VERSION = 1
CATALOG_JSON = "catalog.json"
RECORDINGS_FILE = "recordings.parquet"
FRAMES_DIR = "frames"
STATE_DIR = "state"
ORPHAN_GRACE = 5.0  # s a killed run's worker gets to die before its files are left for a later run
ROW_GROUP = 256  # frames per Parquet row group: bounds memory while writing and reading

_vec = lambda n: pa.list_(pa.float64(), n)  # noqa: E731 - fixed-size float64 vector type

FRAME_SCHEMA = pa.schema([
    pa.field("recording_id", pa.string(), nullable=False),
    pa.field("frame_index", pa.int32(), nullable=False),     # 0.. among kept frames
    pa.field("source_index", pa.int64(), nullable=False),    # decoded-frame number, all chapters
    pa.field("chapter", pa.int16(), nullable=False),         # 0-based
    pa.field("time", pa.float64(), nullable=False),          # s from the recording start (pts)
    pa.field("source_pts", pa.int64(), nullable=False),      # in the chapter stream's time base
    pa.field("jpeg", pa.binary(), nullable=False),
    pa.field("width", pa.int32(), nullable=False),
    pa.field("height", pa.int32(), nullable=False),
    pa.field("pose", _vec(7)),                # tx ty tz qx qy qz qw, camera-to-world, OpenCV camera
    pa.field("pose_valid", pa.bool_(), nullable=False),
    pa.field("action", _vec(3)),              # normalised translation to the next kept frame, camera t
    pa.field("raw_action", _vec(3)),          # the same, unnormalised (pose units)
    pa.field("rot_delta", _vec(3)),           # rotation vector of inv(T_t) @ T_t+1, radians
    pa.field("action_valid", pa.bool_(), nullable=False),
    pa.field("gripper", pa.float32()),        # finger opening 0 closed .. 1 open, if known
    pa.field("imu_orientation", _vec(4)),     # xyzw camera-to-world from CORI, world = first camera
    pa.field("gravity", _vec(3)),             # unit gravity direction, OpenCV camera frame
    pa.field("gyro_mean", _vec(3)),           # rad/s over [t, t_next), OpenCV camera frame
    pa.field("gyro_std", _vec(3)),
    pa.field("accel_mean", _vec(3)),          # m/s², specific force, OpenCV camera frame
    pa.field("accel_std", _vec(3)),
    pa.field("imu_samples", pa.int32()),
    pa.field("pose_quality", pa.float32()),   # VO inlier ratio 0..1 of the frame's pose; null otherwise
    pa.field("pose_segment", pa.int32()),     # VO map segment of the pose; poses of two are not comparable
], metadata={b"format": FORMAT.encode(), b"format_version": str(FORMAT_VERSION).encode()})

RECORDING_SCHEMA = pa.schema([
    pa.field("id", pa.string(), nullable=False),
    pa.field("name", pa.string(), nullable=False),
    pa.field("source_files", pa.list_(pa.string()), nullable=False),
    pa.field("env", pa.string(), nullable=False),
    pa.field("task", pa.string(), nullable=False),
    pa.field("status", pa.string(), nullable=False),         # "ok" or "error"
    pa.field("error", pa.string()),
    pa.field("duration", pa.float64()),                      # s
    pa.field("fps", pa.float64()),                           # source average frame rate
    pa.field("width", pa.int32()),                           # source, displayed (after rotation)
    pa.field("height", pa.int32()),
    pa.field("codec", pa.string()),
    pa.field("bit_depth", pa.int32()),
    pa.field("rotation", pa.int32()),                        # degrees applied to the pixels
    pa.field("camera_model", pa.string()),
    pa.field("telemetry", pa.bool_()),
    pa.field("pose_source", pa.string()),                    # "sidecar:tum", "none", ...
    pa.field("action_norm", pa.string()),
    pa.field("action_scale", pa.float64()),                  # the divisor of run-max, else 1
    pa.field("frames_kept", pa.int64()),
    pa.field("frames_lost", pa.int64()),                     # frames that failed to decode
    pa.field("poses_valid", pa.int64()),
    pa.field("settings", pa.string(), nullable=False),       # JSON of the settings that made it
    pa.field("software_version", pa.string(), nullable=False),
], metadata={b"format": FORMAT.encode(), b"format_version": str(FORMAT_VERSION).encode()})


def frames_path(catalog: Path, recording_id: str) -> Path:
    return Path(catalog) / FRAMES_DIR / f"{recording_id}.parquet"


def state_path(catalog: Path, recording_id: str) -> Path:
    return Path(catalog) / STATE_DIR / f"{recording_id}.json"


def write_frames(path: Path, batches: Iterable[pa.RecordBatch]) -> int:
    """Stream record batches into ``path`` (temporary name, then rename); returns rows written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp, rows = partial(path), 0
    with pq.ParquetWriter(tmp, FRAME_SCHEMA, compression="zstd") as writer:
        for batch in batches:
            writer.write_batch(batch, row_group_size=ROW_GROUP)
            rows += batch.num_rows
    os.replace(tmp, path)
    return rows


def write_recordings(catalog: Path, rows: list[dict]) -> None:
    """Rebuild recordings.parquet from rows (sorted by env, name, id for a stable order)."""
    rows = sorted(rows, key=lambda r: (r["env"], r["name"], r["id"]))
    table = pa.Table.from_pylist(rows, schema=RECORDING_SCHEMA)
    path = Path(catalog) / RECORDINGS_FILE
    tmp = partial(path)
    pq.write_table(table, tmp, compression="zstd")
    os.replace(tmp, path)


def read_state_rows(catalog: Path) -> list[dict]:
    folder = Path(catalog) / STATE_DIR
    if not folder.is_dir():
        return []
    return [json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))]


def read_recordings(catalog: Path) -> pa.Table:
    return pq.read_table(Path(catalog) / RECORDINGS_FILE)


def read_frames(catalog: Path, recording_id: str, columns: list[str] | None = None) -> pa.Table:
    return pq.read_table(frames_path(catalog, recording_id), columns=columns)


def partial_owner(path: Path) -> int | None:
    """The pid in a temporary file's name; None for a name without one."""
    m = _PARTIAL_NAME.search(Path(path).name)
    return int(m[1]) if m and m[1] else None


_PARTIAL_NAME = re.compile(re.escape(PARTIAL) + r"(?:-(\d+))?$")


def remove_partials(catalog: Path, *, grace: float = ORPHAN_GRACE) -> int:
    """Delete the temporary files of processes that are gone; returns how many.

    Call it holding the catalog's write lock: a writer still alive is then a worker
    of a killed run, which dies with its parent within moments; it gets ``grace``
    seconds, and the files of one that still runs after that are left for a later run.
    """
    found = [p for p in Path(catalog).rglob(f"*{PARTIAL}*") if _PARTIAL_NAME.search(p.name)]
    deadline, removed = time.monotonic() + grace, 0
    for p in sorted(found):
        pid = partial_owner(p)
        while _other_live(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        if _other_live(pid):
            log.warning("%s: process %d still writes it; left for a later run", p, pid)
            continue
        p.unlink(missing_ok=True)
        removed += 1
    return removed


def _other_live(pid: int | None) -> bool:
    return pid is not None and pid != os.getpid() and process_alive(pid)
