"""The shard set on disk, written down once: names, keys, the per-sample JSON, the version.

A shard set (format ``FORMAT`` version ``FORMAT_VERSION``) is a folder::

    shards/
      train-000000.tar, train-000001.tar, val-000000.tar, test-000000.tar, ...
      index.parquet        one row per sample (INDEX_SCHEMA)
      manifest.json        version, options, catalog fingerprint, per-shard sha256/count/bytes,
                           train action mean and std
      train.wids.json ...  wids-shard-index-v1, one per split, for wids.ShardListDataset
      README.md            the dataset card

Each tar holds samples in recording order. A sample is two members sharing a
key: ``<key>.jpg`` (the catalog's JPEG bytes, not re-encoded) and
``<key>.json`` (``SAMPLE_FIELDS``, every field present in every sample, null
where unknown). Keys are ``<recording>_<frame:06d>``: no dots, because
webdataset splits key and extension at the first dot of the file name.

A sample with ``is_context = true`` is a copy of a frame whose home is another
shard, repeated so that every (t, t + offset) pair whose anchor is in a shard
can be formed inside it. Context samples are never anchors nor BC samples.
They are written at the end of their shard and keep their home sample's key.

Version 2 added ``pose_segment`` to the sample JSON. ``play verify`` checks this
version only (rebuild an older set with ``play shard --overwrite``); the readers
also read version 1 sets, whose samples lack it.

Key rule (what ``play verify`` checks): keys are unique within a shard; across
the set, each key occurs exactly once with ``is_context = false`` (its home) and
may recur only as context copies in other shards. ``(shard, key)`` identifies a
sample, in the tars and in ``index.parquet`` alike; wids ``nsamples`` counts
context copies too, since wids indexes tar members.
"""

from __future__ import annotations

from dataclasses import dataclass

import pyarrow as pa

FORMAT = "playful-shards"
FORMAT_VERSION = 2  # 2: pose_segment
SPLITS = ("train", "val", "test")
SHARD_PATTERN = "{split}-{index:06d}.tar"
INDEX_FILE = "index.parquet"
MANIFEST_FILE = "manifest.json"
CARD_FILE = "README.md"
WIDS_PATTERN = "{split}.wids.json"
WIDS_FORMAT = "wids-shard-index-v1"
MTIME = 0  # tar member mtime, fixed for byte-identical shards; an int (a float adds a pax header per member)

# Field name -> JSON type(s) of every sample's .json; "null" where a value may be missing.
SAMPLE_FIELDS: dict[str, tuple[str, ...]] = {
    "key": ("string",),
    "recording": ("string",),      # recording id (catalog)
    "recording_name": ("string",),  # e.g. GX010001
    "env": ("string",),
    "task": ("string",),
    "split": ("string",),
    "frame_index": ("integer",),   # kept-frame index in the recording
    "time": ("number",),           # s from the recording start
    "pose": ("array", "null"),     # [tx, ty, tz, qx, qy, qz, qw] camera-to-world, OpenCV camera
    "pose_valid": ("boolean",),
    "pose_segment": ("integer", "null"),  # VO: poses of two segments are not comparable; null otherwise
    "action": ("array", "null"),   # normalised translation to the next kept frame, camera t frame
    "raw_action": ("array", "null"),
    "rot_delta": ("array", "null"),  # rotation vector, radians
    "action_valid": ("boolean",),
    "gripper": ("number", "null"),
    "partner": ("string", "null"),  # key of frame t + offset when this sample is an anchor
    "offset": ("integer",),
    "is_context": ("boolean",),
}


def sample_key(recording_id: str, frame_index: int) -> str:
    """``<recording>_<frame:06d>``; recording ids are hex, so the key has no dots."""
    if "." in recording_id or "/" in recording_id:
        raise ValueError(f"recording id {recording_id!r} may not contain '.' or '/'")
    return f"{recording_id}_{frame_index:06d}"


def shard_name(split: str, index: int) -> str:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid: {', '.join(SPLITS)}")
    return SHARD_PATTERN.format(split=split, index=index)


@dataclass(frozen=True)
class Segment:
    """A contiguous run of one recording's kept frames, [start, stop) in frame_index."""

    recording: str
    split: str
    start: int
    stop: int

    def __len__(self) -> int:
        return self.stop - self.start


INDEX_SCHEMA = pa.schema([
    pa.field("key", pa.string(), nullable=False),
    pa.field("shard", pa.string(), nullable=False),
    pa.field("split", pa.string(), nullable=False),
    pa.field("recording", pa.string(), nullable=False),
    pa.field("env", pa.string(), nullable=False),
    pa.field("task", pa.string(), nullable=False),
    pa.field("frame_index", pa.int32(), nullable=False),
    pa.field("time", pa.float64(), nullable=False),
    pa.field("action", pa.list_(pa.float64(), 3)),
    pa.field("action_valid", pa.bool_(), nullable=False),
    pa.field("partner", pa.string()),
    pa.field("is_context", pa.bool_(), nullable=False),
], metadata={b"format": FORMAT.encode(), b"format_version": str(FORMAT_VERSION).encode()})
