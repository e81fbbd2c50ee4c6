"""GoPro GPMF KLV format: parse a payload into a KLV tree, decode values, encode KLVs.

Wire format (gopro/gpmf-parser README, GPMF_parser.c): every KLV is a FourCC key,
one type char, one struct-size byte and a big-endian 16-bit repeat, then
``struct_size * repeat`` bytes of big-endian data padded with zeros to 32 bits.
Type 0 nests more KLVs (DEVC > STRM > ...). Zero 32-bit words between KLVs are
skipped, as the reference parser does (GPMF_KEY_END).

Parsing is strict and bounded: every read is checked against the enclosing
nest, nesting is limited to 16 levels (GPMF_NEST_LIMIT), and anything malformed
raises :class:`GPMFError` naming the source, the byte offset and the problem.
"""

from __future__ import annotations

import logging
import re
import struct
from dataclasses import dataclass
from typing import Sequence

import numpy as np

log = logging.getLogger(__name__)

__all__ = [
    "GPMFError", "KLV", "NEST", "MAX_DEPTH", "TYPE_SIZES", "parse", "walk",
    "decode_numeric", "decode_strings", "decode_complex", "complex_dtype", "expand_type",
    "encode", "encode_klv", "encode_nest", "encode_numeric", "encode_string",
    "encode_strings", "encode_complex",
]

NEST = "\0"
MAX_DEPTH = 16  # GPMF_NEST_LIMIT in GPMF_parser.h
# Bytes per element of each type char (GPMF_SizeofType; 'u' is UTF-8 text).
TYPE_SIZES = {
    "b": 1, "B": 1, "c": 1, "u": 1, "s": 2, "S": 2, "l": 4, "L": 4, "f": 4,
    "F": 4, "q": 4, "j": 8, "J": 8, "d": 8, "Q": 8, "U": 16, "G": 16,
}
COMPLEX, COMPRESSED = "?", "#"
# Big-endian numpy dtype per numeric type char; q/Q are Q15.16 / Q31.32 fixed point.
_DTYPES = {
    "b": ">i1", "B": ">u1", "s": ">i2", "S": ">u2", "l": ">i4", "L": ">u4",
    "f": ">f4", "j": ">i8", "J": ">u8", "d": ">f8", "q": ">i4", "Q": ">i8",
}
_FIXED_POINT = {"q": 2.0**-16, "Q": 2.0**-32}
_NON_NUMERIC_FIELDS = {"c": "S1", "u": "S1", "F": "S4", "U": "S16", "G": "S16"}
_VALID_TYPES = set(TYPE_SIZES) | {COMPLEX, COMPRESSED, NEST}
_FOURCC_RE = re.compile(rb"[A-Za-z0-9 ]{4}")
_HEADER = struct.Struct(">4scBH")


class GPMFError(ValueError):
    """Malformed or unsupported GPMF; the message names the source and byte offset."""


@dataclass(frozen=True)
class KLV:
    """One key-length-value entry; ``data`` is the packed value without padding."""

    key: str
    type: str  # one type char; NEST ("\0") for nested KLVs
    struct_size: int
    repeat: int
    data: bytes = b""
    children: tuple["KLV", ...] = ()
    offset: int = 0  # byte offset of the header in the parsed buffer

    @property
    def nested(self) -> bool:
        return self.type == NEST

    def find(self, key: str) -> "KLV | None":
        """The first direct child with this key, or None."""
        return next((c for c in self.children if c.key == key), None)


def parse(data: bytes, *, source: str = "<bytes>") -> tuple[KLV, ...]:
    """Parse a GPMF buffer (e.g. one gpmd payload) into its top-level KLVs."""
    buf = memoryview(bytes(data))
    return _parse_level(buf, 0, len(buf), 1, source, "the buffer")


def _parse_level(buf: memoryview, pos: int, end: int, depth: int, source: str,
                 where: str) -> tuple[KLV, ...]:
    items: list[KLV] = []
    while pos < end:
        if end - pos < 8:
            if any(buf[pos:end]):
                raise GPMFError(f"{source}: byte {pos}: {end - pos} trailing bytes in "
                                f"{where} are too short for a KLV header (truncated?)")
            break
        if buf[pos:pos + 4] == b"\0\0\0\0":  # GPMF_KEY_END filler word
            pos += 4
            continue
        klv, pos = _parse_one(buf, pos, end, depth, source, where)
        items.append(klv)
    return tuple(items)


def _parse_one(buf: memoryview, pos: int, end: int, depth: int, source: str,
               where: str) -> tuple[KLV, int]:
    raw_key, type_b, ssize, repeat = _HEADER.unpack_from(buf, pos)
    if not _FOURCC_RE.fullmatch(raw_key):
        raise GPMFError(f"{source}: byte {pos}: invalid FourCC {bytes(raw_key)!r} "
                        f"in {where} (not GPMF, or corrupt)")
    key, typ = raw_key.decode("ascii"), type_b.decode("latin-1")
    if typ not in _VALID_TYPES:
        raise GPMFError(f"{source}: byte {pos}: KLV {key!r} has unknown type char {typ!r}")
    size = ssize * repeat
    stop = pos + 8 + ((size + 3) & ~3)
    if stop > end:
        raise GPMFError(f"{source}: byte {pos}: KLV {key!r} struct size {ssize} x repeat "
                        f"{repeat} = {size} bytes overruns {where}, which ends at byte {end}")
    _check_struct_size(key, typ, ssize, repeat, pos, source)
    data = bytes(buf[pos + 8:pos + 8 + size])
    children: tuple[KLV, ...] = ()
    if typ == NEST:
        if depth >= MAX_DEPTH:
            raise GPMFError(f"{source}: byte {pos}: KLV {key!r} nests deeper than "
                            f"{MAX_DEPTH} levels")
        children = _parse_level(buf, pos + 8, stop, depth + 1, source,
                                f"{key} at byte {pos}")
    return KLV(key, typ, ssize, repeat, data, children, pos), stop


def _check_struct_size(key: str, typ: str, ssize: int, repeat: int, pos: int,
                       source: str) -> None:
    if repeat and ssize == 0:
        raise GPMFError(f"{source}: byte {pos}: KLV {key!r} has struct size 0 with "
                        f"repeat {repeat}")
    tsize = TYPE_SIZES.get(typ)
    if tsize and ssize % tsize:
        raise GPMFError(f"{source}: byte {pos}: KLV {key!r} struct size {ssize} is not a "
                        f"multiple of the {tsize}-byte type {typ!r}")


def walk(klvs: Sequence[KLV], depth: int = 0):
    """Yield ``(depth, klv)`` for every KLV, depth first."""
    for klv in klvs:
        yield depth, klv
        yield from walk(klv.children, depth + 1)


# ---- decoding values ---------------------------------------------------------------


def decode_numeric(klv: KLV, *, source: str = "<bytes>") -> np.ndarray:
    """(repeat, elements) array of a numeric KLV in native byte order.

    Integer and float types keep their dtype; fixed-point q/Q become float64.
    """
    dtype = _DTYPES.get(klv.type)
    if dtype is None:
        raise GPMFError(f"{source}: byte {klv.offset}: KLV {klv.key!r} type {klv.type!r} "
                        "is not numeric")
    n = klv.struct_size // np.dtype(dtype).itemsize
    arr = np.frombuffer(klv.data, dtype=dtype).reshape(klv.repeat, n)
    if klv.type in _FIXED_POINT:
        return arr.astype(np.float64) * _FIXED_POINT[klv.type]
    return arr.astype(np.dtype(dtype).newbyteorder("="))


def decode_strings(klv: KLV, *, source: str = "<bytes>") -> tuple[str, ...]:
    """Text ('c' Latin-1, 'u' UTF-8), FourCC ('F'), UTC date ('U') or GUID ('G', hex).

    A 'c'/'u' KLV with struct size 1 is one string of ``repeat`` chars; otherwise it
    is ``repeat`` fixed-width strings (e.g. per-axis SIUN).
    """
    t, data = klv.type, klv.data
    if t in "cu":
        width = klv.repeat if klv.struct_size == 1 else klv.struct_size
        enc = "latin-1" if t == "c" else "utf-8"
        chunks = [data[i:i + width] for i in range(0, len(data), width)] if width else []
        try:
            return tuple(c.split(b"\0")[0].decode(enc).rstrip() for c in chunks)
        except UnicodeDecodeError as err:
            raise GPMFError(f"{source}: byte {klv.offset}: KLV {klv.key!r} is not valid "
                            f"UTF-8: {err}") from None
    width = {"F": 4, "U": 16, "G": 16}.get(t)
    if width is None:
        raise GPMFError(f"{source}: byte {klv.offset}: KLV {klv.key!r} type {t!r} is not text")
    chunks = [data[i:i + width] for i in range(0, len(data), width)]
    if t == "G":
        return tuple(c.hex() for c in chunks)
    return tuple(c.decode("latin-1").rstrip("\0") for c in chunks)


def expand_type(type_string: str, *, source: str = "<bytes>") -> str:
    """Expand a TYPE string's arrays: ``"f[3]L"`` -> ``"fffL"`` (GPMF_ExpandComplexTYPE)."""
    out, i = [], 0
    while i < len(type_string):
        ch = type_string[i]
        m = re.match(r"\[(\d+)\]", type_string[i:])
        if m:
            count = int(m.group(1))
            if not out or len(out) + count > 65:
                raise GPMFError(f"{source}: TYPE {type_string!r} has a misplaced or too "
                                "large array count")
            out.extend(out[-1] * (count - 1))
            i += m.end()
            continue
        if ch not in TYPE_SIZES:
            raise GPMFError(f"{source}: TYPE {type_string!r} has unsupported char {ch!r}")
        out.append(ch)
        i += 1
    if not out or len(out) > 64:  # the reference expands into a 64-char buffer
        raise GPMFError(f"{source}: TYPE {type_string!r} expands to {len(out)} fields")
    return "".join(out)


def complex_dtype(expanded: str) -> np.dtype:
    """Structured big-endian dtype for an expanded TYPE string; fields f0, f1, ..."""
    return np.dtype([(f"f{i}", _DTYPES.get(c) or _NON_NUMERIC_FIELDS[c])
                     for i, c in enumerate(expanded)])


def decode_complex(klv: KLV, type_string: str, *, source: str = "<bytes>") -> np.ndarray:
    """(repeat,) structured array of a '?' KLV described by a preceding TYPE."""
    dtype = complex_dtype(expand_type(type_string, source=f"{source}: byte {klv.offset}"))
    if dtype.itemsize != klv.struct_size:
        raise GPMFError(f"{source}: byte {klv.offset}: KLV {klv.key!r} struct size "
                        f"{klv.struct_size} != {dtype.itemsize} bytes of TYPE {type_string!r}")
    return np.frombuffer(klv.data, dtype=dtype)


# ---- encoding ----------------------------------------------------------------------


def encode_klv(key: str, typ: str, struct_size: int, repeat: int, data: bytes) -> bytes:
    """Header + data + zero padding to 32 bits."""
    kb = key.encode("ascii")
    if not _FOURCC_RE.fullmatch(kb):
        raise GPMFError(f"cannot encode: invalid FourCC {key!r}")
    if typ not in _VALID_TYPES or not (0 <= struct_size <= 255 and 0 <= repeat <= 0xFFFF):
        raise GPMFError(f"cannot encode {key!r}: type {typ!r} struct size {struct_size} "
                        f"repeat {repeat} out of range (size <= 255, repeat <= 65535)")
    if len(data) != struct_size * repeat:
        raise GPMFError(f"cannot encode {key!r}: {len(data)} data bytes != struct size "
                        f"{struct_size} x repeat {repeat}")
    pad = b"\0" * (-len(data) % 4)
    return _HEADER.pack(kb, typ.encode("latin-1"), struct_size, repeat) + data + pad


def encode_nest(key: str, children: Sequence[bytes]) -> bytes:
    """A type-0 KLV holding already-encoded children (struct size 1 as GoPro writes it)."""
    body = b"".join(children)
    if len(body) <= 0xFFFF:
        return encode_klv(key, NEST, 1, len(body), body)
    return encode_klv(key, NEST, 4, len(body) // 4, body)  # children are 32-bit aligned


def encode_numeric(key: str, typ: str, values) -> bytes:
    """Numeric KLV from an array: shape (repeat, elements), (repeat,) or a scalar."""
    arr = np.asarray(values)
    arr = arr.reshape(1, 1) if arr.ndim == 0 else arr.reshape(arr.shape[0], -1)
    dtype = _DTYPES.get(typ)
    if dtype is None:
        raise GPMFError(f"cannot encode {key!r}: type {typ!r} is not numeric")
    if typ in _FIXED_POINT:
        arr = np.round(arr / _FIXED_POINT[typ])
    if np.issubdtype(np.dtype(dtype), np.integer) and arr.size:
        info = np.iinfo(np.dtype(dtype))
        if arr.min() < info.min or arr.max() > info.max:
            raise GPMFError(f"cannot encode {key!r}: values outside the range of type {typ!r}")
    return encode_klv(key, typ, arr.shape[1] * np.dtype(dtype).itemsize, arr.shape[0],
                      arr.astype(dtype).tobytes())


def encode_string(key: str, text: str, typ: str = "c") -> bytes:
    """One string as struct size 1, repeat = length ('c' Latin-1 or 'u' UTF-8)."""
    raw = text.encode("latin-1" if typ == "c" else "utf-8")
    return encode_klv(key, typ, 1, len(raw), raw)


def encode_strings(key: str, texts: Sequence[str], typ: str = "c") -> bytes:
    """Fixed-width strings (struct size = longest), e.g. per-element SIUN."""
    enc = "latin-1" if typ == "c" else "utf-8"
    raws = [t.encode(enc) for t in texts]
    width = max(len(r) for r in raws)
    return encode_klv(key, typ, width, len(raws), b"".join(r.ljust(width, b"\0") for r in raws))


def encode_complex(key: str, type_string: str, records: np.ndarray) -> bytes:
    """'?' KLV from a structured array (or rows convertible to one) matching TYPE."""
    dtype = complex_dtype(expand_type(type_string))
    arr = np.asarray(records).astype(dtype) if np.asarray(records).dtype.names else \
        np.array([tuple(r) for r in records], dtype=dtype)
    return encode_klv(key, COMPLEX, dtype.itemsize, len(arr), arr.tobytes())


def encode(klv: KLV) -> bytes:
    """Re-encode a parsed KLV (and its children); padding is written as zeros."""
    if klv.nested:
        body = b"".join(encode(c) for c in klv.children)
        if len(body) != klv.struct_size * klv.repeat:
            return encode_nest(klv.key, [body])
        return encode_klv(klv.key, NEST, klv.struct_size, klv.repeat, body)
    return encode_klv(klv.key, klv.type, klv.struct_size, klv.repeat, klv.data)
