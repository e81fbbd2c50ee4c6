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

A recording's row is a ``RecordingRow`` in memory; it becomes a dict only at the
edges, in ``state/<id>.json`` and ``recordings.parquet``. Readers accept every
version in ``READ_VERSIONS``: a version 1 frames file may lack the columns of
``OPTIONAL_IN_V1``, which read as null (``with_v1_defaults``).
"""

from __future__ import annotations

import json
import logging
import os
import re
import time
from collections.abc import Iterable, Mapping
from dataclasses import MISSING, dataclass, fields
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from playful.atomic import PARTIAL, partial, write_json_atomic
from playful.ingest.lock import process_alive

log = logging.getLogger(__name__)

FORMAT = "playful-catalog"
FORMAT_VERSION = 2
READ_VERSIONS = (1, 2)  # 2 is 1 with OPTIONAL_IN_V1 in every frames file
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

# Frame columns that version 1 files written before them lack. Null is what they mean there: not from VO,
# or from VO before segments, where the first frame after a re-initialisation has pose_valid false instead.
OPTIONAL_IN_V1 = ("pose_quality", "pose_segment")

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


@dataclass(frozen=True)
class RecordingRow:
    """One recording: a row of recordings.parquet (RECORDING_SCHEMA, same names) and its ``state/<id>.json``.

    Fields a recording did not get to (a file that failed early) are None. ``warnings``
    lives in ``state/`` only: why to doubt an ok recording (e.g. its poses).
    """

    id: str
    name: str  # the first chapter's stem, e.g. GX010001
    source_files: tuple[str, ...]
    env: str
    task: str
    status: str  # "ok" or "error"
    settings: str  # JSON of the settings that made the row, with their fingerprint
    software_version: str
    error: str | None = None  # names the file; None when ok
    duration: float | None = None  # s, all chapters
    fps: float | None = None  # the source's average frame rate
    width: int | None = None  # source, displayed (after rotation)
    height: int | None = None
    codec: str | None = None
    bit_depth: int | None = None
    rotation: int | None = None  # degrees applied to the pixels
    camera_model: str | None = None
    telemetry: bool | None = None
    pose_source: str | None = None  # "sidecar:tum", "vo", "vo+imu", "none", ...
    action_norm: str | None = None
    action_scale: float | None = None  # the divisor of run-max, else 1
    frames_kept: int | None = None
    frames_lost: int | None = None  # frames that failed to decode
    poses_valid: int | None = None
    warnings: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_dict(self) -> dict:
        """The ``state/<id>.json`` object: every column, plus ``warnings`` when there are some.

        ``recordings.parquet`` takes the same dicts; its schema keeps only the columns."""
        d = {f.name: getattr(self, f.name) for f in RECORDING_SCHEMA}
        d["source_files"] = list(self.source_files)
        if self.warnings:
            d["warnings"] = list(self.warnings)
        return d

    @classmethod
    def from_dict(cls, d: Mapping) -> RecordingRow:
        """From a ``state/<id>.json`` object or a recordings.parquet row; absent columns are None."""
        if not isinstance(d, Mapping):
            raise ValueError(f"a recording row must be an object, got {type(d).__name__}")
        missing = [f.name for f in _ROW_REQUIRED if d.get(f.name) is None]
        if missing:
            raise ValueError(f"a recording row needs {', '.join(missing)}")
        values = {f.name: d[f.name] for f in fields(cls) if f.name in d}
        values["source_files"] = tuple(d["source_files"])
        values["warnings"] = tuple(d.get("warnings") or ())
        return cls(**values)


_ROW_REQUIRED = [f for f in fields(RecordingRow) if f.default is MISSING and f.default_factory is MISSING]
REQUIRED_COLUMNS = (*(f.name for f in _ROW_REQUIRED), "frames_kept")  # what readers of recordings.parquet rely on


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


def write_recordings(catalog: Path, rows: Iterable[RecordingRow]) -> None:
    """Rebuild recordings.parquet from rows (sorted by env, name, id for a stable order)."""
    rows = sorted(rows, key=lambda r: (r.env, r.name, r.id))
    table = pa.Table.from_pylist([r.to_dict() for r in rows], schema=RECORDING_SCHEMA)
    path = Path(catalog) / RECORDINGS_FILE
    tmp = partial(path)
    pq.write_table(table, tmp, compression="zstd")
    os.replace(tmp, path)


def write_state(catalog: Path, row: RecordingRow) -> None:
    """``state/<id>.json``: written last, it marks the recording complete."""
    write_json_atomic(state_path(catalog, row.id), row.to_dict())


def read_state(path: Path) -> RecordingRow:
    """One ``state/<id>.json``; ValueError naming the file when it is unreadable or not a row."""
    try:
        return RecordingRow.from_dict(json.loads(Path(path).read_text()))
    except (OSError, ValueError, TypeError) as err:
        raise ValueError(f"{path}: {err}") from err


def read_state_rows(catalog: Path) -> list[RecordingRow]:
    folder = Path(catalog) / STATE_DIR
    if not folder.is_dir():
        return []
    return [read_state(p) for p in sorted(folder.glob("*.json"))]


def read_catalog_json(catalog: Path) -> dict | None:
    """catalog.json, checked: ValueError naming it when unreadable, foreign or of a version not in READ_VERSIONS.
    None for a folder without one."""
    path = Path(catalog) / CATALOG_JSON
    if not path.is_file():
        return None
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{path} is unreadable: {err}") from err
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("format_version") not in READ_VERSIONS:
        found = (meta.get("format"), meta.get("format_version")) if isinstance(meta, dict) else (None, None)
        raise ValueError(f"{path}: format {found[0]!r} version {found[1]!r}; this playful reads {FORMAT!r} "
                         f"versions {', '.join(map(str, READ_VERSIONS))}")
    return meta


def read_recordings(catalog: Path) -> list[RecordingRow]:
    """recordings.parquet rows; ValueError naming the file when it is missing, unreadable or foreign."""
    read_catalog_json(catalog)
    path = Path(catalog) / RECORDINGS_FILE
    if not path.is_file():
        raise ValueError(f"{path} not found: --catalog must be a folder written by `play ingest`")
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as err:
        raise ValueError(f"{path} is unreadable: {err}") from err
    missing = set(REQUIRED_COLUMNS) - set(table.column_names)
    if missing:
        raise ValueError(f"{path} lacks columns {sorted(missing)}")
    try:
        return [RecordingRow.from_dict(r) for r in table.to_pylist()]
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from err


def with_v1_defaults(table: pa.Table, columns: Iterable[str]) -> pa.Table:
    """``table`` with each of ``columns`` in OPTIONAL_IN_V1 that it lacks appended, all null."""
    for name in columns:
        if name in OPTIONAL_IN_V1 and name not in table.column_names:
            field = FRAME_SCHEMA.field(name)
            table = table.append_column(field, pa.nulls(table.num_rows, field.type))
    return table


def readable_columns(names: Iterable[str], columns: Iterable[str]) -> list[str]:
    """The ``columns`` to ask a frames file with column ``names`` for; ``with_v1_defaults`` adds the rest."""
    have = set(names)
    return [c for c in columns if c in have or c not in OPTIONAL_IN_V1]


def read_frames(catalog: Path, recording_id: str, columns: list[str] | None = None) -> pa.Table:
    """A recording's frames (every FRAME_SCHEMA column when ``columns`` is None), v1 files included."""
    path = frames_path(catalog, recording_id)
    columns = FRAME_SCHEMA.names if columns is None else columns
    table = pq.read_table(path, columns=readable_columns(pq.read_schema(path).names, columns))
    return with_v1_defaults(table, columns).select(columns)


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
