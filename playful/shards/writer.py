"""Samples -> WebDataset tar shards, one split at a time, every shard self-contained for pairs.

A sample entering ``write_shards`` is a plain dict ``{"__key__": key, "jpg": bytes,
"meta": dict}``; ``meta`` holds exactly ``format.SAMPLE_FIELDS`` and becomes the
``.json`` member. Samples come in split, recording, frame order.

Shard cuts: a shard is closed before the sample that would make the finished tar
file (512-byte headers, members padded to 512, the 1024-byte end marker, padding
to tar's 10240-byte record) larger than ``shard_size``, counting the context
copies the cut would need. A shard always takes at least one sample.

Context rule: where a recording crosses a cut, the partners (t + offset) of the
anchors before the cut are copied to the end of the shard with ``is_context:
true`` and ``partner: null``. A copy keeps its home sample's key, so keys are
unique within a shard, and unique across the set among non-context samples;
``(shard, key)`` identifies every sample. Context copies are never anchors.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import tarfile
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from . import format as fmt

log = logging.getLogger(__name__)

BLOCK = tarfile.BLOCKSIZE    # 512: tar header and member padding unit
RECORD = tarfile.RECORDSIZE  # 10240: a closed tar stream is padded to a multiple of this
TAR_USER = TAR_GROUP = "playful"  # fixed owner names: part of the byte-identical output
MODE = 0o444                      # member mode (webdataset.TarWriter's default, which the writer used)
# An int: tarfile's PAX format (its default; the bytes tar_header reproduces) adds a 1 KiB
# pax header to every member whose mtime is a float, even 0.0.
MTIME = fmt.MTIME


# One encoder for all samples: json.dumps with options builds a new one per call.
_JSON = json.JSONEncoder(sort_keys=True, separators=(",", ":"), allow_nan=False)


def _finite(value):
    """NaN and inf -> None (JSON null), recursively through dicts and lists."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def encode_meta(meta: dict) -> bytes:
    """Deterministic JSON of one sample: exactly SAMPLE_FIELDS, sorted keys, no NaN."""
    if meta.keys() != fmt.SAMPLE_FIELDS.keys():
        extra, missing = set(meta) - set(fmt.SAMPLE_FIELDS), set(fmt.SAMPLE_FIELDS) - set(meta)
        raise ValueError(f"sample {meta.get('key')!r}: fields must be SAMPLE_FIELDS; "
                         f"extra {sorted(extra)}, missing {sorted(missing)}")
    try:
        text = _JSON.encode(meta)
    except ValueError:  # a NaN or inf somewhere: the rare slow path
        text = _JSON.encode(_finite(meta))
    return text.encode()


def header_bytes(name: str) -> int:
    """Header bytes of a member: 512, plus a pax header where the name needs one (> 100 bytes)."""
    if len(name) <= tarfile.LENGTH_NAME and name.isascii():
        return BLOCK
    info = tarfile.TarInfo(name)
    info.mtime, info.uname, info.gname = MTIME, TAR_USER, TAR_GROUP
    return len(info.tobuf(tarfile.PAX_FORMAT))


def member_bytes(name: str, size: int) -> int:
    """Bytes one tar member takes: its header(s) plus the data padded to 512."""
    return header_bytes(name) + -(-size // BLOCK) * BLOCK


def tar_file_bytes(members: int) -> int:
    """Size of the closed tar file holding ``members`` bytes of members."""
    return -(-(members + 2 * BLOCK) // RECORD) * RECORD


def _sample_bytes(key: str, jpg: int, json_: int) -> int:
    """Tar bytes of a sample: its two members."""
    return member_bytes(f"{key}.jpg", jpg) + member_bytes(f"{key}.json", json_)


def _context_json_len(meta: dict, home_len: int) -> int:
    # Exact, without encoding: the compact sorted JSON differs only in "is_context":false -> true
    # and "partner":"<key>" -> null.
    partner = meta["partner"]
    return home_len - 1 - (0 if partner is None else len(json.dumps(partner)) - 4)


def encode_samples(samples: Iterable[dict]) -> Iterator[dict]:
    """Stage: add the ``json`` bytes of each sample's meta and the tar bytes of it and its context copy."""
    for sample in samples:
        data = encode_meta(sample["meta"])
        key, jpg = sample["__key__"], len(sample["jpg"])
        yield {**sample, "json": data, "_bytes": _sample_bytes(key, jpg, len(data)),
               "_context_bytes": _sample_bytes(key, jpg, _context_json_len(sample["meta"], len(data)))}


def context_copy(sample: dict) -> dict:
    """The sample as a context copy: same key and JPEG, ``is_context`` true, no partner."""
    meta = {**sample["meta"], "is_context": True, "partner": None}
    data = encode_meta(meta)
    return {"__key__": sample["__key__"], "jpg": sample["jpg"], "meta": meta, "json": data,
            "_bytes": sample["_context_bytes"]}


@dataclass(frozen=True)
class ShardInfo:
    """One written tar: what manifest.json records per shard."""

    name: str
    split: str
    sha256: str
    samples: int          # home samples (not context)
    context_samples: int
    bytes: int


class _Lookahead:
    """The sample stream with a peek and a keyed read-ahead (partners lie ``offset`` samples ahead)."""

    def __init__(self, samples: Iterable[dict]):
        self._it, self._buf, self._by_key = iter(samples), deque(), {}

    def _read(self) -> bool:
        nxt = next(self._it, None)
        if nxt is not None:
            self._buf.append(nxt)
            self._by_key[nxt["__key__"]] = nxt
        return nxt is not None

    def peek(self) -> dict | None:
        return self._buf[0] if self._buf or self._read() else None

    def pop(self) -> dict:
        sample = self._buf.popleft()
        del self._by_key[sample["__key__"]]
        return sample

    def get(self, key: str, within: int) -> dict:
        """The coming sample with this key, at most ``within`` samples ahead, reading ahead as needed."""
        while key not in self._by_key:
            # bounded: a partner that never comes must not pull the rest of the stream into memory
            assert len(self._buf) <= within and self._read(), f"partner {key} is not within {within} samples"
        return self._by_key[key]


def _header_template() -> tuple[bytes, int]:
    """tarfile's header of an empty-named, empty member with the writer's fields; its checksum base.

    The base is the checksum of the template less its (NUL) name and its size field's bytes, so a
    member's checksum is the base plus the byte sums of its name and size field.
    """
    info = tarfile.TarInfo("")
    info.mode, info.mtime, info.uname, info.gname = MODE, MTIME, TAR_USER, TAR_GROUP
    buf = info.tobuf(tarfile.PAX_FORMAT, tarfile.ENCODING, "surrogateescape")
    assert len(buf) == BLOCK, "the template needs no pax header"
    return buf, sum(buf[:148]) + 8 * ord(" ") + sum(buf[156:]) - sum(buf[124:136])


_TEMPLATE, _CHKSUM_BASE = _header_template()
_MODE_TO_SIZE = _TEMPLATE[100:124]       # mode, uid, gid: fixed
_MTIME_FIELD = _TEMPLATE[136:148]        # mtime: fixed
_TYPE_TO_END = _TEMPLATE[156:]           # type, linkname, magic, version, uname, gname, dev*, prefix
_SIZE_LIMIT = 8 ** 11                   # larger sizes overflow the size field: tarfile adds a pax header
_NUL = bytes(RECORD)                    # padding and the end marker are slices of this


def tar_header(name: str, size: int) -> bytes:
    """The header bytes ``tarfile`` (PAX format, its default) writes for a member of ``size`` bytes.

    Members are regular files with the fixed mode, mtime and owner above. A short ASCII name
    takes one ustar block, built here from the template (tarfile's per-member TarInfo copy,
    field encoding and checksum are most of what it spends per member); any other name goes
    to tarfile itself, which puts a pax header first.
    """
    if len(name) <= tarfile.LENGTH_NAME and name.isascii() and 0 <= size < _SIZE_LIMIT:
        raw, field_ = name.encode("ascii"), b"%011o\0" % size
        chksum = _CHKSUM_BASE + sum(raw) + sum(field_)
        return b"".join((raw, _NUL[:tarfile.LENGTH_NAME - len(raw)], _MODE_TO_SIZE, field_, _MTIME_FIELD,
                         b"%06o\0 " % chksum, _TYPE_TO_END))
    info = tarfile.TarInfo(name)
    info.size, info.mode, info.mtime, info.uname, info.gname = size, MODE, MTIME, TAR_USER, TAR_GROUP
    return info.tobuf(tarfile.PAX_FORMAT, tarfile.ENCODING, "surrogateescape")


class _TarStream:
    """A tar file written straight to disk, sha256-hashed and counted on the way through.

    The bytes are those ``tarfile.open(mode="w|")`` (what webdataset.TarWriter opens) writes
    for the same members: headers from ``tar_header``, data padded to 512, two zero blocks at
    the end, zeros up to a whole 10240-byte record. Members gather as a list of buffers (the
    JPEG bytes are not copied) written ~1 MiB at a time with one writev; tarfile instead copies
    every member through its 10 KiB record buffer and writes it 10 KiB at a time.

    Hashing is in line, not on a thread: on 2 cores a thread hashing and writing the ~1 MiB
    batches measured no faster; hashing here saves reading every shard back.
    """

    FLUSH_BYTES = 1 << 20

    def __init__(self, path: Path):
        self._f, self.sha, self.count = open(path, "wb", buffering=0), hashlib.sha256(), 0
        self._parts: list = []
        self._pending = 0

    def add(self, name: str, data) -> None:
        """Append one member: header, data, padding."""
        size = len(data)
        header, pad = tar_header(name, size), -size % BLOCK
        update, parts = self.sha.update, self._parts
        update(header)
        update(data)
        parts.append(header)
        parts.append(data)
        if pad:
            zeros = _NUL[:pad]
            update(zeros)
            parts.append(zeros)
        self._pending += len(header) + size + pad
        if self._pending >= self.FLUSH_BYTES or len(parts) >= _IOV_MAX - 3:
            self._flush()

    def _flush(self) -> None:
        parts, self._parts = self._parts, []
        n, self.count, self._pending = self._pending, self.count + self._pending, 0
        if not parts:
            return
        done = _writev(self._f.fileno(), parts) if _writev else 0
        if done < n:  # a short write (or no writev): the rest in one piece
            rest = memoryview(b"".join(parts))[done:]
            while rest:
                rest = rest[self._f.write(rest):]

    def close(self) -> str:
        """End the tar (two zero blocks, padding to a record), close the file; the sha256 hex digest."""
        end = 2 * BLOCK + -(self.count + self._pending + 2 * BLOCK) % RECORD
        zeros = _NUL[:end]
        self.sha.update(zeros)
        self._parts.append(zeros)
        self._pending += end
        self._flush()
        self._f.close()
        return self.sha.hexdigest()

    def abort(self) -> None:
        self._f.close()


_writev = getattr(os, "writev", None)  # not on Windows: there the parts are joined and written
try:
    _IOV_MAX = min(os.sysconf("SC_IOV_MAX"), 1024)  # buffers one writev takes
except (AttributeError, ValueError, OSError):
    _IOV_MAX = 1024
if _IOV_MAX < 16:  # -1: no limit reported
    _IOV_MAX = 1024


@dataclass
class _OpenShard:
    """A tar being written: its running size and the partners it still owes."""

    name: str
    split: str
    path: Path
    members: int = 0                    # tar bytes of the members written so far
    metas: list[dict] = field(default_factory=list)
    owed: dict[str, int] = field(default_factory=dict)  # partner key -> bytes of its context copy, in order
    owed_bytes: int = 0

    def __post_init__(self):
        self._tar = _TarStream(self.path)

    def bytes_with(self, sample: dict, partner: dict | None) -> int:
        """Member bytes if ``sample`` were added and the shard then closed with its context."""
        owed = self.owed_bytes - self.owed.get(sample["__key__"], 0)
        return self.members + sample["_bytes"] + owed + (partner["_context_bytes"] if partner else 0)

    def add(self, sample: dict, partner: dict | None) -> None:
        key = sample["__key__"]
        self._tar.add(key + ".jpg", sample["jpg"])  # webdataset's member order: extensions sorted
        self._tar.add(key + ".json", sample["json"])
        self.members += sample["_bytes"]
        self.metas.append(sample["meta"])
        self.owed_bytes -= self.owed.pop(sample["__key__"], 0)
        if partner is not None:
            self.owed[partner["__key__"]] = partner["_context_bytes"]
            self.owed_bytes += partner["_context_bytes"]

    def close(self, stream: _Lookahead) -> tuple[ShardInfo, list[dict]]:
        """Append the owed context copies, close the tar, return its info and the metas written."""
        # each owed partner was read ahead when its anchor was added: no further reading
        home, contexts = len(self.metas), [stream.get(key, 0) for key in list(self.owed)]
        for sample in contexts:
            self.add(context_copy(sample), None)
        sha256 = self._tar.close()
        expected = tar_file_bytes(self.members)
        assert self._tar.count == expected, f"{self.path}: wrote {self._tar.count} bytes, planned {expected}"
        info = ShardInfo(self.name, self.split, sha256, home, len(contexts), self._tar.count)
        log.info("wrote %s: %d samples + %d context, %d bytes", info.name, home, len(contexts), info.bytes)
        return info, self.metas

    def abort(self) -> None:
        self._tar.abort()


def write_shards(samples: Iterable[dict], folder: Path, *, shard_size: int
                 ) -> Iterator[tuple[ShardInfo, list[dict]]]:
    """Stage: write samples into ``folder/<split>-NNNNNN.tar``; yield (info, metas) per closed shard.

    ``metas`` are the written samples' fields in tar order, context copies last.
    """
    stream, shard, counts = _Lookahead(encode_samples(samples)), None, dict.fromkeys(fmt.SPLITS, 0)
    try:
        while (sample := stream.peek()) is not None:
            split, key = sample["meta"]["split"], sample["meta"]["partner"]
            partner = stream.get(key, sample["meta"]["offset"]) if key is not None else None
            if shard is not None and (shard.split != split  # nothing is owed there: pairs stay in a segment
                                      or tar_file_bytes(shard.bytes_with(sample, partner)) > shard_size):
                yield _close(shard, stream, shard_size)
                shard = None
            if shard is None:
                name = fmt.shard_name(split, counts[split])
                counts[split] += 1
                shard = _OpenShard(name, split, Path(folder) / name)
            shard.add(stream.pop(), partner)
        if shard is not None:
            yield _close(shard, stream, shard_size)
            shard = None
    finally:
        if shard is not None:  # a failure or an abandoned generator: no half-written tar stays open
            shard.abort()


def _close(shard: _OpenShard, stream: _Lookahead, shard_size: int) -> tuple[ShardInfo, list[dict]]:
    info, metas = shard.close(stream)
    if info.bytes > shard_size:
        log.warning("%s is %d bytes, over --shard-size %d: one sample and its partners do not fit",
                    info.name, info.bytes, shard_size)
    return info, metas
