"""Shard tars read safely: URLs -> validated samples, with every failure counted and reported.

    stats = ReadStats()
    raw = read_shards([{"url": "shards/train-000000.tar"}], stats=stats, handler=warn_and_continue)
    for sample in parse_samples(raw, stats=stats, handler=warn_and_continue):
        sample["key"], sample["meta"]["partner"], decode_jpeg(sample["jpg"])   # (3, H, W) uint8 RGB

Shards come from other labs and are untrusted: only ``.jpg``, ``.json`` and plain ``.npy`` members (at
most ``MAX_MEMBER_BYTES``) are read; every other member (``.pyd``, ``.pth``, ``.pickle``, ...) is skipped
unread and counted, never unpickled. A shard that fails (truncated, not a tar, a failed ``pipe:``
command or HTTP status) is counted once and the rest of it skipped; a sample with a missing member, a
``.json`` over ``MAX_JSON_BYTES`` (skipped unread), JSON that does not parse (nesting too deep for the
parser included) or a field of the wrong type is counted and skipped. Both go to the ``handler`` (webdataset
convention: True skips, False stops the stream, raising stops with the error). ``playful.shards.readers``
builds the training views on top.
"""

from __future__ import annotations

import io
import json
import logging
import math
import multiprocessing as mp
import tarfile
from collections import Counter
from typing import Callable, Iterable, Iterator

import cv2
import numpy as np
import torch
import torch.utils.data
import webdataset as wds
from webdataset.tariterators import base_plus_ext

log = logging.getLogger(__name__)

SAFE_EXTENSIONS = frozenset({"jpg", "json", "npy"})  # the only members ever read from a shard
MAX_MEMBER_BYTES = 64 << 20  # a larger member is skipped unread: no frame is that big
MAX_JSON_BYTES = 1 << 20     # a sample's JSON is about 1 KB; a larger one makes a bad sample, unread

_FLOAT_MAX = int(np.finfo(np.float64).max)

Handler = Callable[[Exception], bool]


class ShardError(ValueError):
    """A shard or sample that cannot be read; the message names the shard (and the key)."""


class ReadStats:
    """Counters of one reader, in shared memory so that its DataLoader workers count into it too.

    shards / bad_shards: read to the end / given up on; samples / bad_samples: complete and valid /
    skipped; dropped_members: members not read (unsafe extension or oversized); missing_partners:
    anchors whose partner never came. Each process adds to its own row (no lock); reads sum the rows.
    """

    FIELDS = ("shards", "bad_shards", "samples", "bad_samples", "dropped_members", "missing_partners")
    ROWS = 65  # the main process, then DataLoader workers 0..63 (more share rows modulo 64)

    def __init__(self, counts: dict[str, int] | None = None):
        self._values = mp.RawArray("q", self.ROWS * len(self.FIELDS))  # no SemLock: fork or spawn alike
        for i, field in enumerate(self.FIELDS):
            self._values[i] = int((counts or {}).get(field, 0))

    def add(self, field: str, n: int = 1) -> None:
        info = torch.utils.data.get_worker_info()
        row = 0 if info is None else 1 + info.id % (self.ROWS - 1)
        self._values[row * len(self.FIELDS) + self.FIELDS.index(field)] += n

    def as_dict(self) -> dict[str, int]:
        k = len(self.FIELDS)
        return {f: sum(self._values[i::k]) for i, f in enumerate(self.FIELDS)}

    def __getattr__(self, field: str) -> int:
        if field not in ReadStats.FIELDS:
            raise AttributeError(field)
        return self.as_dict()[field]

    def __getstate__(self):
        # Shared memory travels only to a process being started (DataLoader workers, fork or spawn);
        # any other pickle gets a snapshot of the counts.
        spawning = mp.context.get_spawning_popen() is not None
        return {"values": self._values} if spawning else {"counts": self.as_dict()}

    def __setstate__(self, state):
        self._values = state["values"] if "values" in state else ReadStats(state["counts"])._values

    def __repr__(self) -> str:
        return f"ReadStats({self.as_dict()})"


def warn_and_continue(exn: Exception) -> bool:
    """The default handler: log, skip the bad shard or sample, go on (webdataset's sleeps 0.5 s)."""
    log.warning("%s", exn)
    return True


def report(exn: Exception, field: str, *, stats: ReadStats, handler: Handler) -> bool:
    """Count a failure, hand it to the handler; False means stop the stream (webdataset convention)."""
    stats.add(field)
    return bool(handler(exn))


# ---- shards -> raw samples -----------------------------------------------------------------------


def read_shards(sources: Iterable[dict], *, stats: ReadStats, handler: Handler,
                give_up: int | None = None) -> Iterator[dict]:
    """{"url"} -> raw samples {"__key__", "__url__", ext: bytes} of jpg/json/npy members, shard by shard.

    A shard that fails is counted once and the rest of it skipped; ``give_up`` shards in a row that
    yield nothing raise (a resampled stream over unreadable shards would otherwise spin forever).
    """
    empty_in_row = 0
    for source in sources:
        url, count = source["url"], 0
        try:
            for sample in _shard_samples(url, stats):
                count += 1
                yield sample
            stats.add("shards")
        except Exception as exn:  # anything a damaged tar, pipe or server can throw
            err = ShardError(f"shard {url}: unreadable ({exn!r}); skipped the rest of it")
            err.__cause__ = exn
            if not report(err, "bad_shards", stats=stats, handler=handler):
                return
        empty_in_row = 0 if count else empty_in_row + 1
        if give_up is not None and empty_in_row >= give_up:
            raise ShardError(f"no readable sample in the last {empty_in_row} shards drawn (last: {url})")


def _shard_samples(url: str, stats: ReadStats) -> Iterator[dict]:
    """One tar, streamed: consecutive members with the same key form a sample (webdataset rule)."""
    stream, finished = wds.gopen(url), False  # local file, pipe:, http(s) via curl, ...
    try:
        yield from _tar_samples(tarfile.open(fileobj=stream, mode="r|*"), url, stats)
        finished = True
    finally:
        try:
            stream.close()  # a pipe: waits for its command and raises on a failed exit status
        except Exception:
            if finished:
                raise  # a command that failed after its last byte still makes a bad shard
            # stopped early or already failing: the command's exit status says nothing more


def _tar_samples(tar: tarfile.TarFile, url: str, stats: ReadStats) -> Iterator[dict]:
    sample, dropped = None, Counter()
    for member in tar:
        tar.members = []  # stream mode keeps every TarInfo otherwise
        key, ext = base_plus_ext(member.name)
        if not member.isreg() or key is None:
            continue
        ext = ext.lower()
        if ext not in SAFE_EXTENSIONS or member.size > MAX_MEMBER_BYTES:
            dropped[ext] += 1  # skipped unread: never decoded, never unpickled
            stats.add("dropped_members")
            continue
        if sample is not None and sample["__key__"] != key:
            yield sample
            sample = None
        sample = sample or {"__key__": key, "__url__": url}
        if ext in sample:
            sample["__error__"] = f"duplicate member {member.name}"
        if ext == "json" and member.size > MAX_JSON_BYTES:  # never read whole, never parsed
            sample["__error__"] = (f"{member.name} is {member.size} bytes, over the {MAX_JSON_BYTES >> 20} MiB "
                                   "limit of a sample's JSON")
            sample[ext] = None
            continue
        sample[ext] = tar.extractfile(member).read()
    if sample is not None:
        yield sample
    if dropped:
        log.warning("shard %s: skipped %d members of other types or over %d MiB, unread: %s",
                    url, sum(dropped.values()), MAX_MEMBER_BYTES >> 20, dict(dropped))


# ---- raw samples -> parsed samples ---------------------------------------------------------------

# field -> required Python type(s) of the JSON fields the readers rely on
_META_TYPES = {"key": str, "recording": str, "frame_index": int, "offset": int, "is_context": bool,
               "action_valid": bool, "partner": (str, type(None))}


def parse_samples(samples: Iterable[dict], *, stats: ReadStats, handler: Handler) -> Iterator[dict]:
    """Raw samples -> {"key", "url", "jpg" bytes, "meta" dict[, "npy" array]}; bad ones counted, skipped."""
    for raw in samples:
        try:
            sample = _parse(raw)
        except ShardError as exn:
            if not report(exn, "bad_samples", stats=stats, handler=handler):
                return
            continue
        stats.add("samples")
        yield sample


def _parse(raw: dict) -> dict:
    where = f"shard {raw['__url__']}, sample {raw['__key__']}"
    if "__error__" in raw or "jpg" not in raw or "json" not in raw:
        raise ShardError(f"{where}: {raw.get('__error__') or 'needs a .jpg and a .json member'}")
    try:
        meta = json.loads(raw["json"])
    except (ValueError, RecursionError) as exn:  # RecursionError: nesting deeper than the parser's stack
        raise ShardError(f"{where}: JSON does not parse ({type(exn).__name__}: {str(exn):.200})") from None
    problem = _meta_problem(meta, raw["__key__"])
    if problem:
        raise ShardError(f"{where}: {problem}")
    out = {"key": raw["__key__"], "url": raw["__url__"], "jpg": raw["jpg"], "meta": meta}
    if "npy" in raw:
        try:
            out["npy"] = load_npy(raw["npy"])
        except Exception as exn:  # object arrays (pickles) included; numpy's header parser raises several types
            raise ShardError(f"{where}: .npy member is not a plain array "
                             f"({type(exn).__name__}: {str(exn):.200})") from None
    return out


def _meta_problem(meta, key: str) -> str | None:
    if not isinstance(meta, dict):
        return "JSON is not an object"
    for field, types in _META_TYPES.items():
        value = meta.get(field)
        if not isinstance(value, types) or (types is int and isinstance(value, bool)):
            return f"field {field!r} is {short_repr(value)}, expected {types}"
    if meta["key"] != key:
        return f"JSON key {short_repr(meta['key'])} differs from the member key"
    action = meta.get("action")
    if meta["action_valid"] and not (isinstance(action, list) and len(action) == 3 and all(map(is_finite, action))):
        return f"action_valid but action is {short_repr(action)}, expected 3 finite numbers"
    return None


def is_finite(value) -> bool:
    """A JSON number that is a finite float64 (an integer too large for a float is not)."""
    if isinstance(value, float):
        return math.isfinite(value)
    return isinstance(value, int) and not isinstance(value, bool) and abs(value) <= _FLOAT_MAX


def short_repr(value, limit: int = 200) -> str:
    """repr for messages about untrusted values: cut to ``limit`` characters, safe on deep nesting."""
    try:
        text = repr(value)
    except RecursionError:
        return f"<{type(value).__name__} nested too deep to show>"
    return text if len(text) <= limit else text[:limit] + "..."


def load_npy(data: bytes) -> np.ndarray:
    """A plain .npy member; object arrays (pickles) raise ValueError instead of running code."""
    return np.load(io.BytesIO(data), allow_pickle=False)


def decode_jpeg(data: bytes) -> torch.Tensor | None:
    """JPEG bytes -> (3, H, W) uint8 RGB tensor (a view of the decoded (H, W, 3) buffer), or None if they
    are not a whole JPEG."""
    if data[-2:] != b"\xff\xd9":
        return None  # no end-of-image marker: libjpeg would hand back a grey-filled partial frame
    # EXIF orientation ignored: poses refer to the stored pixel grid.
    flags = cv2.IMREAD_IGNORE_ORIENTATION | getattr(cv2, "IMREAD_COLOR_RGB", cv2.IMREAD_COLOR)
    try:
        hwc = cv2.imdecode(np.frombuffer(data, np.uint8), flags)  # (H, W, 3)
    except cv2.error:  # OpenCV raises on some hostile headers rather than returning None
        return None
    if hwc is None:
        return None
    if not hasattr(cv2, "IMREAD_COLOR_RGB"):  # OpenCV < 4.10 decodes BGR only
        cv2.cvtColor(hwc, cv2.COLOR_BGR2RGB, dst=hwc)
    # A planar copy would cost ~15% of the decode; the strided view is what conv nets like anyway.
    return torch.from_numpy(hwc).permute(2, 0, 1)
