"""``shard(config)``: catalog -> selected segments -> tars -> index, manifest, wids indexes, card.

    from playful.shards import ShardConfig
    from playful.shards.build import shard
    summary = shard(ShardConfig(catalog="catalog", out="shards", fraction=0.1))

The set is built in ``<out>.partial-<pid>`` beside ``out`` and renamed into place
at the end, so ``out`` is either the previous set or the new one, never a mix.
Frames are read one recording, one Parquet row group at a time: memory is bounded
by a row group plus the open shard's bookkeeping, never all JPEGs.
"""

from __future__ import annotations

import functools
import json
import logging
import os
import shutil
import time
from bisect import bisect_right
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from itertools import groupby
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from playful import __version__
from playful.ingest import catalog as cat
from playful.ingest.catalog import RecordingRow, read_recordings
from playful.ingest.lock import catalog_lock, process_alive
from playful.overwrite import Output, check_inputs, check_not_working_folder, check_replaceable, json_record

from . import format as fmt
from .card import render_card
from .config import ShardConfig
from .manifest import (
    IndexWriter,
    SplitSummary,
    Tally,
    build_manifest,
    describe_catalog,
    file_sha256,
    write_descriptors,
)
from .select import select_segments
from .writer import ShardInfo, write_shards

log = logging.getLogger(__name__)

FRAME_COLUMNS = ["recording_id", "frame_index", "time", "jpeg", "pose", "pose_valid", "action", "raw_action",
                 "rot_delta", "action_valid", "gripper", "pose_segment"]
PARTIAL = ".partial-"  # <out>.partial-<pid>: a set being built
OLD = ".old-"          # <out>.old-<pid>: the previous set, for the moment of the swap


@dataclass(frozen=True)
class ShardSummary:
    out: Path
    shards: tuple[ShardInfo, ...]
    splits: dict[str, SplitSummary]
    up_to_date: bool        # nothing was written: the set there already matched
    seconds: float

    @classmethod
    def from_manifest(cls, out: Path, manifest: dict, up_to_date: bool, seconds: float) -> ShardSummary:
        shards = tuple(ShardInfo(**s) for s in manifest["shards"])
        splits = {name: SplitSummary.from_dict(s) for name, s in manifest["splits"].items()}
        return cls(Path(out), shards, splits, up_to_date, seconds)


# --- the catalog, read and checked (read_recordings: catalog.py) ------------------------------------


def open_frames(catalog: Path, rec: RecordingRow) -> pq.ParquetFile:
    """The recording's frames file, checked against its row; ValueError naming the file."""
    path = cat.frames_path(catalog, rec.id)
    if not path.is_file():
        raise ValueError(f"{path} not found: the catalog lists recording {rec.name} ({rec.id})")
    try:
        pf = pq.ParquetFile(path)
    except (OSError, pa.ArrowException) as err:
        raise ValueError(f"{path} is unreadable: {err}") from err
    missing = set(FRAME_COLUMNS) - set(pf.schema_arrow.names) - set(cat.OPTIONAL_IN_V1)
    if missing:
        raise ValueError(f"{path} lacks columns {sorted(missing)}")
    if pf.metadata.num_rows != rec.frames_kept:
        raise ValueError(f"{path} has {pf.metadata.num_rows} frames; recordings.parquet says frames_kept "
                         f"{rec.frames_kept} for {rec.name}")
    return pf


def _row_groups(pf: pq.ParquetFile, segments: list[fmt.Segment]) -> Iterator[tuple[int, int]]:
    """(row group, first row) of the row groups that hold a selected frame; row = frame_index."""
    first = 0
    for g in range(pf.metadata.num_row_groups):
        n = pf.metadata.row_group(g).num_rows
        if any(s.start < first + n and first < s.stop for s in segments):
            yield g, first
        first += n


def _read_group(pf: pq.ParquetFile, path: Path, group: int, first: int, rec_id: str) -> list[dict]:
    try:
        table = pf.read_row_group(group, columns=cat.readable_columns(pf.schema_arrow.names, FRAME_COLUMNS))
    except (OSError, pa.ArrowException) as err:
        raise ValueError(f"{path}: row group {group} is unreadable: {err}") from err
    table = cat.with_v1_defaults(table, FRAME_COLUMNS)
    index = table.column("frame_index").to_numpy()
    if not np.array_equal(index, np.arange(first, first + len(index))):
        raise ValueError(f"{path}: frame_index must run 0, 1, ... in row order; row group {group} "
                         f"starts {index[:3].tolist()} at row {first}")
    if table.column("recording_id").unique().to_pylist() != [rec_id]:
        raise ValueError(f"{path}: recording_id is not {rec_id} in every row")
    return table.to_pylist()


def _gripper(value):
    # float32 in the catalog: its shortest repr, not float64 noise (0.3, not 0.30000001192092896)
    return None if value is None else float(str(np.float32(value)))


def _meta(rec: RecordingRow, seg: fmt.Segment, row: dict, offset: int) -> dict:
    t = row["frame_index"]
    partner = fmt.sample_key(rec.id, t + offset) if t + offset < seg.stop else None
    return {"key": fmt.sample_key(rec.id, t), "recording": rec.id, "recording_name": rec.name,
            "env": rec.env, "task": rec.task, "split": seg.split, "frame_index": t, "time": row["time"],
            "pose": row["pose"], "pose_valid": row["pose_valid"], "pose_segment": row["pose_segment"],
            "action": row["action"], "raw_action": row["raw_action"], "rot_delta": row["rot_delta"],
            "action_valid": row["action_valid"],
            "gripper": _gripper(row["gripper"]), "partner": partner, "offset": offset, "is_context": False}


def recording_samples(catalog: Path, rec: RecordingRow, segments: list[fmt.Segment],
                      offset: int) -> Iterator[dict]:
    """Stage source: the selected frames of one recording as writer samples, in frame order."""
    pf, path = open_frames(catalog, rec), cat.frames_path(catalog, rec.id)
    starts = [s.start for s in segments]  # sorted, non-overlapping
    for group, first in _row_groups(pf, segments):
        for row in _read_group(pf, path, group, first, rec.id):
            k = bisect_right(starts, row["frame_index"]) - 1
            seg = segments[k] if k >= 0 and row["frame_index"] < segments[k].stop else None
            if seg is not None:
                meta = _meta(rec, seg, row, offset)
                yield {"__key__": meta["key"], "jpg": row["jpeg"], "meta": meta}


def catalog_samples(catalog: Path, segments: list[fmt.Segment], recordings: dict[str, RecordingRow],
                    offset: int) -> Iterator[dict]:
    """Stage source: every selected frame, in segment order (split, recording, start)."""
    for rec_id, segs in groupby(segments, key=lambda s: s.recording):
        yield from recording_samples(catalog, recordings[rec_id], list(segs), offset)


# --- the output folder -------------------------------------------------------------------------


def _differing(previous: dict, config: ShardConfig) -> dict[str, tuple]:
    """Options that differ from the set already in OUT (``out`` itself aside; paths compared resolved)."""
    now = {k: v for k, v in config.to_json_dict().items() if k not in ("out", "overwrite")}
    diff = {k: (previous.get(k), v) for k, v in now.items() if previous.get(k) != v}
    if "catalog" in diff and Path(previous["catalog"]).resolve() == config.catalog.resolve():
        del diff["catalog"]
    return diff


def _not_a_shard_set(folder: Path) -> str | None:
    """None when the folder's manifest.json says it is a shard set, else why not."""
    manifest, why = json_record(folder / fmt.MANIFEST_FILE)
    if manifest is None:
        return why
    if manifest.get("format") != fmt.FORMAT:
        return f"{fmt.MANIFEST_FILE} has format {manifest.get('format')!r}, not {fmt.FORMAT!r}"
    return None


# What --overwrite may replace: a folder of the names format.py gives (SHARD_PATTERN's tars, ...) whose
# manifest says it is a shard set.
SHARD_SET = Output("a playful shard set",
                   (*(f"{split}-*.tar" for split in fmt.SPLITS), fmt.INDEX_FILE, fmt.MANIFEST_FILE, fmt.CARD_FILE,
                    fmt.WIDS_PATTERN.format(split="*")), _not_a_shard_set)


def prepare_output(config: ShardConfig) -> dict | None:
    """Fail before any work when OUT cannot take this set; the manifest there when its options match.

    OUT may never be, or hold, the catalog, nor be the current folder (the set is renamed into
    place); a set there is replaced only when OUT holds a shard set and nothing else.
    """
    out = config.out
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")
    check_inputs(out, {"the catalog it reads": config.catalog})
    check_not_working_folder(out)
    if not out.is_dir() or not any(out.iterdir()):
        return None
    if config.overwrite:
        check_replaceable(out, SHARD_SET)
    path = out / fmt.MANIFEST_FILE
    try:
        previous = json.loads(path.read_text())
        if not isinstance(previous, dict) or not isinstance(previous.get("options", {}), dict):
            raise ValueError("it is not a manifest object")
    except (OSError, ValueError) as err:
        if config.overwrite:
            return None
        raise ValueError(f"--out {out} holds files but no readable {fmt.MANIFEST_FILE} ({err}); "
                         "choose another --out or pass --overwrite") from err
    diff = _differing(previous.get("options", {}), config)
    if diff and not config.overwrite:
        listed = ", ".join(f"{k} (there {old!r}, now {new!r})" for k, (old, new) in diff.items())
        raise ValueError(f"--out {out} holds a shard set made with other options: {listed}; "
                         "choose another --out or pass --overwrite")
    if not config.overwrite:
        check_replaceable(out, SHARD_SET)  # rebuilt in place when the catalog changed: nothing foreign in it
    return None if diff else previous


def _intact(out: Path, manifest: dict, fingerprint: str) -> bool:
    """The set in OUT was made by this playful from this catalog and its files are all there."""
    if manifest.get("software_version") != __version__ or manifest.get("format_version") != fmt.FORMAT_VERSION:
        return False
    if manifest.get("catalog", {}).get("fingerprint") != fingerprint:
        return False
    files = [(s["name"], s["bytes"]) for s in manifest["shards"]]
    extra = [fmt.INDEX_FILE, fmt.CARD_FILE] + [fmt.WIDS_PATTERN.format(split=s) for s in manifest["splits"]]
    return (all((out / n).is_file() and (out / n).stat().st_size == b for n, b in files)
            and all((out / n).is_file() for n in extra))


def _remove_stale(out: Path) -> None:
    """Temporary folders of runs that died (their pid is gone) beside OUT."""
    for tmp in out.parent.iterdir():
        kind, _, pid = tmp.name[len(out.name):].rpartition("-")
        if (tmp.name.startswith(out.name) and kind + "-" in (PARTIAL, OLD) and pid.isdigit()
                and not process_alive(int(pid))):
            log.info("removing %s, left by a run that stopped", tmp)
            shutil.rmtree(tmp, ignore_errors=True)


def _install(tmp: Path, out: Path) -> None:
    """Rename the finished set into place; the previous one is moved aside first and removed after."""
    old = out.with_name(f"{out.name}{OLD}{os.getpid()}")
    if out.exists():
        os.rename(out, old)
    try:
        os.rename(tmp, out)
    except OSError:
        if old.exists():
            os.rename(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)


# --- the whole command -------------------------------------------------------------------------


def write_shard_set(config: ShardConfig, folder: Path, rows: list[RecordingRow], catalog: dict, *,
                    shard_size: int | None = None, on_shard: Callable[[ShardInfo], None] | None = None) -> dict:
    """Write a complete set into an existing empty ``folder`` (not atomic: ``shard`` wraps it).

    ``catalog`` is ``describe_catalog(config.catalog, rows)``; ``shard_size`` overrides
    ``config.shard_size`` (tests use shards below the 1MB option minimum).
    """
    folder = Path(folder)
    segments = select_segments(rows, config)
    check_pairs(segments, rows, config)
    recordings = {r.id: r for r in rows}
    for rec_id in dict.fromkeys(s.recording for s in segments):
        open_frames(config.catalog, recordings[rec_id])  # every frames file checked before any tar
    tally, index = Tally(), IndexWriter(folder / fmt.INDEX_FILE)
    try:
        samples = catalog_samples(config.catalog, segments, recordings, config.offset)
        for info, metas in write_shards(samples, folder, shard_size=shard_size or config.shard_size):
            index.add(info.name, metas)
            tally.add(info, metas)
            if on_shard is not None:
                on_shard(info)
    finally:
        index.close()
    manifest = build_manifest(config, catalog, tally, file_sha256(folder / fmt.INDEX_FILE))
    (folder / fmt.CARD_FILE).write_text(render_card(manifest))
    write_descriptors(folder, manifest)  # manifest.json last
    return manifest


def check_pairs(segments: list[fmt.Segment], rows: list[RecordingRow], config: ShardConfig) -> None:
    """ValueError when ``config.offset`` leaves no (t, t + offset) pair in any selected segment."""
    if any(len(s) > config.offset for s in segments):
        return
    picked = {s.recording for s in segments}
    longest = max((int(r.frames_kept) for r in rows if r.id in picked), default=0)
    span = max((len(s) for s in segments), default=0)
    pieces = f" and the longest selected segment {span} (--segment-frames {config.segment_frames})" \
        if span < longest else ""
    raise ValueError(f"--offset {config.offset} leaves no (t, t + offset) pair: the longest recording has {longest} "
                     f"kept frames{pieces}; choose an --offset below {span}")


def _reading_catalog(fn):
    """Run ``fn(config, ...)`` holding ``config.catalog``'s shared lock: no ingest writes it meanwhile."""
    @functools.wraps(fn)
    def locked(config: ShardConfig, *args, **kwargs):
        if not Path(config.catalog).is_dir():
            return fn(config, *args, **kwargs)  # read_recordings names what is wrong
        with catalog_lock(config.catalog, shared=True):
            return fn(config, *args, **kwargs)
    return locked


@_reading_catalog
def shard(config: ShardConfig, on_shard: Callable[[ShardInfo], None] | None = None) -> ShardSummary:
    """Build the shard set of ``config`` in ``config.out``; ``on_shard`` is called as each tar is closed.

    Refuses (ValueError) an OUT holding a set with other options unless ``overwrite``;
    with the same options and an unchanged catalog it reports the set up to date.
    """
    start = time.perf_counter()
    rows = read_recordings(config.catalog)
    previous = prepare_output(config)
    catalog = describe_catalog(config.catalog, rows)
    if previous is not None and _intact(config.out, previous, catalog["fingerprint"]):
        log.info("%s is up to date", config.out)
        return ShardSummary.from_manifest(config.out, previous, True, time.perf_counter() - start)
    config.out.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale(config.out)
    tmp = config.out.with_name(f"{config.out.name}{PARTIAL}{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)  # our own pid's leftover, if any
    try:
        tmp.mkdir()
        manifest = write_shard_set(config, tmp, rows, catalog, on_shard=on_shard)
        _install(tmp, config.out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ShardSummary.from_manifest(config.out, manifest, False, time.perf_counter() - start)
