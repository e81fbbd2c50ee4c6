"""GoPro telemetry: the gpmd track of an MP4 <-> per-sensor time series.

Reading: :func:`read_gpmd_payloads` (PyAV) -> :func:`decode_payloads` -> one
:class:`SensorSeries` per FourCC, scaled and axis-transformed exactly as GoPro's
reference parser (gpmf-parser ``GPMF_ScaledData``) returns them:

* value = raw / SCAL (one SCAL, or one per element); complex '?' KLVs use TYPE;
* then MTRX if it is a calibration (any entry other than 0/±1), otherwise the
  matrix built from ORIN/ORIO; a pure 0/±1 MTRX without ORIN/ORIO is ignored.

Timing rule (that of py-gpmf-parser's ``GoProTelemetryExtractor``): the ``n``
samples of a KLV in payload ``i`` (MP4 time span ``[t_in, t_out)``) get
``t_in + k * (t_out - t_in) / n + offset``, where ``offset`` is the stream's
first-sample time from GPMF_utils ``GetGPMFSampleRate`` (PRECISE flag): with STMP,
``(STMP_first - STMP of SHUT in that payload) / 1e6 - TIMO``; without STMP, the
intercept of a least-squares line through (payload end time, cumulative samples).
Times are seconds from the start of the gpmd track and may be slightly negative
(IMU samples taken before the first video frame).

Writing: :func:`encode_payloads` splits series into ~1 s payloads with GoPro's
usual wire types; :func:`add_gpmd_stream` + :func:`mux_payloads` put them in an MP4.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from fractions import Fraction
from pathlib import Path
from typing import Iterator, Sequence

import av
import numpy as np

from playful.ingest import gpmf
from playful.ingest.gpmf import GPMFError, KLV

log = logging.getLogger(__name__)

__all__ = [
    "SensorSeries", "Payload", "Telemetry", "TelemetryFileError", "read_gpmd_payloads",
    "decode_payloads", "read_telemetry", "encode_payloads", "add_gpmd_stream",
    "mux_payloads", "find_gpmd_stream",
]

HANDLER_NAME = "GoPro MET"
# Keys that describe the data KLV that follows rather than being samples
# (GPMF_Reserved in GPMF_parser.c, plus TIMO/QUAN/VERS).
METADATA_KEYS = frozenset(
    "DEVC DVID DVNM STRM STNM SIUN UNIT SCAL TYPE TSMP TICK TOCK EMPT RMRK MTRX ORIN "
    "ORIO STMP STPS PFRM TMPC FREE TIMO QUAN VERS".split())


@dataclass(frozen=True)
class SensorSeries:
    """One telemetry stream; ``values`` are as the reference parser returns them."""

    fourcc: str  # "ACCL"
    name: str  # STNM, e.g. "Accelerometer"
    units: str  # SIUN/UNIT; per-element units joined by "," (GPS5: "deg,deg,m,m/s,m/s")
    times: np.ndarray  # (N,) float64 seconds from recording start
    values: np.ndarray  # (N, k) float64, scaled, axis transform applied
    device: str = ""  # DVNM of the device that wrote it


@dataclass(frozen=True)
class Payload:
    start: float  # seconds
    duration: float  # seconds
    data: bytes


@dataclass(frozen=True)
class Telemetry:
    source: str
    device_name: str
    series: dict[str, SensorSeries]  # keyed by fourcc
    payloads: int


class TelemetryFileError(ValueError):
    """The file is missing, not a media container, or its gpmd track is unreadable."""


# ---- reading the gpmd track ---------------------------------------------------------


def find_gpmd_stream(container):
    """The GPMF data stream: handler name "GoPro MET", else a data stream of codec bin_data.

    ffmpeg maps the 'gpmd' sample entry to codec ``bin_data``; PyAV does not expose
    the codec tag of data streams, so the handler name is checked first.
    """
    data = [s for s in container.streams if s.type == "data"]
    for s in data:
        if HANDLER_NAME in s.metadata.get("handler_name", ""):
            return s
    return next((s for s in data if s.name == "bin_data"), None)


def _open(path: Path):
    try:
        return av.open(str(path))
    except (av.error.FFmpegError, OSError) as err:
        raise TelemetryFileError(f"{path}: cannot open as a media container: {err}") from None


def read_gpmd_payloads(path) -> list[Payload]:
    """All gpmd payloads with their MP4 start/duration (seconds via the time base).

    Raises TelemetryFileError if the file cannot be opened or has no gpmd track.
    """
    payloads = _read_payloads(Path(path))
    if payloads is None:
        raise TelemetryFileError(f"{path}: no GoPro gpmd telemetry track")
    return payloads


def _read_payloads(path: Path) -> list[Payload] | None:
    with _open(path) as container:
        stream = find_gpmd_stream(container)
        if stream is None and not container.streams.video:
            raise TelemetryFileError(f"{path}: not a video (no video or gpmd stream)")
        if stream is None:
            return None
        try:
            packets = [(p.pts, p.duration, bytes(p)) for p in container.demux(stream)
                       if p.size and p.pts is not None]
        except av.error.FFmpegError as err:
            raise TelemetryFileError(f"{path}: error demuxing the gpmd track: {err}") from None
        tb, end = stream.time_base, stream.duration
    out = []
    for i, (pts, dur, data) in enumerate(packets):
        if not dur:  # fall back to the next payload's start, or the track end
            nxt = packets[i + 1][0] if i + 1 < len(packets) else end
            dur = max((nxt or pts) - pts, 0)
        out.append(Payload(float(pts * tb), float(dur * tb), data))
    return out


def read_telemetry(path) -> Telemetry | None:
    """Decode every stream of a GoPro MP4; None if a video file has no gpmd track.

    A file that is not a video (no video or gpmd stream, or not a media container
    at all) raises TelemetryFileError; corrupt GPMF
    raises GPMFError naming the file, payload and byte offset.
    """
    payloads = _read_payloads(Path(path))
    if payloads is None:
        return None
    series = decode_payloads(payloads, source=str(path))
    first = gpmf.parse(payloads[0].data, source=f"{path} payload 0") if payloads else ()
    name = _string(first[0].find("DVNM"), str(path)) if first else ""
    return Telemetry(str(path), name, series, len(payloads))


# ---- decoding: STRM entries, scaling, axis transforms --------------------------------


@dataclass(frozen=True)
class _Entry:
    """The first KLV of one non-metadata key in one STRM, with its preceding metadata."""

    klv: KLV
    meta: dict[str, KLV]  # first KLV of each key before it in the STRM (FindPrev)
    instances: int  # how many KLVs of this key the STRM holds (GPMF_PayloadSampleCount)
    device: str
    source: str

    def number(self, key: str):
        k = self.meta.get(key)
        if k is None or k.type not in "bBsSlLjJfd" or not k.repeat:
            return None
        return gpmf.decode_numeric(k, source=self.source).ravel()[0].item()

    @property
    def samples(self) -> int:
        # GPMF_PayloadSampleCount: instances if repeated, else repeat (an empty KLV is 1)
        return self.instances if self.instances > 1 else max(self.klv.repeat, 1)


def _entries(klvs: Sequence[KLV], source: str) -> Iterator[_Entry]:
    for devc in klvs:
        if devc.key != "DEVC" or not devc.nested:
            raise GPMFError(f"{source}: byte {devc.offset}: top-level KLV {devc.key!r} is "
                            "not a DEVC nest (not GPMF telemetry)")
        device = _string(devc.find("DVNM"), source)
        for strm in devc.children:
            if strm.key == "STRM" and strm.nested:
                yield from _strm_entries(strm, device, source)


def _strm_entries(strm: KLV, device: str, source: str) -> Iterator[_Entry]:
    meta: dict[str, KLV] = {}
    firsts: dict[str, tuple[KLV, dict[str, KLV]]] = {}
    counts: dict[str, int] = {}
    for k in strm.children:
        if k.key in METADATA_KEYS:
            meta.setdefault(k.key, k)
        elif not k.nested:
            firsts.setdefault(k.key, (k, dict(meta)))
            counts[k.key] = counts.get(k.key, 0) + 1
    for key, (k, m) in firsts.items():
        yield _Entry(k, m, counts[key], device, source)


def _scaled(e: _Entry) -> np.ndarray | None:
    """(n, elements) float64 as GPMF_ScaledData returns it, or None if unsupported."""
    with np.errstate(all="ignore"):  # inf/NaN float samples stay inf/NaN, as in C
        raw = _raw(e)
        scales = _scales(e, raw.shape[1]) if raw is not None else None
        if scales is None:
            return None
        values = raw / scales
        m = _axis_matrix(e, raw.shape[1]) if e.klv.type != gpmf.COMPLEX else None
        if m is not None:
            # out[y] = sum_x in[x] * M[y, x], accumulated in the reference's order
            values = sum(values[:, x:x + 1] * m[:, x] for x in range(m.shape[1]))
    return np.ascontiguousarray(values, dtype=np.float64)


def _raw(e: _Entry) -> np.ndarray | None:
    """(n, elements) float64 unscaled samples; None for text and other non-numbers."""
    k, src = e.klv, e.source
    if k.type in "bBsSlLjJfdqQ":
        return gpmf.decode_numeric(k, source=src).astype(np.float64)
    if k.type != gpmf.COMPLEX:
        return None
    try:  # like the reference, a TYPE that does not fit skips the stream
        rec = gpmf.decode_complex(k, _string(e.meta.get("TYPE"), src), source=src)
    except GPMFError as err:
        log.warning("%s; stream skipped", err)
        return None
    if any(rec.dtype[i].kind not in "iuf" for i in range(len(rec.dtype))):
        return None  # text/FourCC fields cannot be scaled (nor can the reference)
    return np.stack([rec[n].astype(np.float64) for n in rec.dtype.names], axis=1)


def _scales(e: _Entry, elements: int) -> np.ndarray | float | None:
    sk = e.meta.get("SCAL")
    if sk is None:
        return 1.0
    if sk.type not in "bBsSlLf" or not sk.repeat:  # the reference's supported SCAL types
        log.warning("%s: byte %d: SCAL of type %r for %s is unsupported; stream skipped",
                    e.source, sk.offset, sk.type, e.klv.key)
        return None
    flat = gpmf.decode_numeric(sk, source=e.source).astype(np.float64).ravel()
    if not np.all(flat[:max(1, min(sk.repeat, elements))]):
        log.warning("%s: byte %d: SCAL of %s contains 0; stream skipped", e.source,
                    sk.offset, e.klv.key)
        return None
    if sk.repeat == 1:
        return flat[0]
    if sk.repeat != elements:
        log.warning("%s: byte %d: %d SCAL values for %d-element %s; stream skipped",
                    e.source, sk.offset, sk.repeat, elements, e.klv.key)
        return None
    return flat[:elements]


def _axis_matrix(e: _Entry, n: int) -> np.ndarray | None:
    """(n, n) output-from-input matrix: calibration MTRX, else ORIN/ORIO, else None."""
    mk = e.meta.get("MTRX")
    if mk is not None and mk.type in "bBsSlLfd":
        m = gpmf.decode_numeric(mk, source=e.source).astype(np.float64).ravel()
        if m.size == n * n and np.any((m != 0) & (np.abs(m) != 1)):
            return m.reshape(n, n)
    orin, orio = e.meta.get("ORIN"), e.meta.get("ORIO")
    if orin is None or orio is None or not len(orin.data) == len(orio.data) == n > 1:
        return None
    # MACRO_SET_MATRIX: same char -> +1, same letter in the other case -> -1
    diff = np.subtract.outer(np.frombuffer(orio.data, np.uint8).astype(int),
                             np.frombuffer(orin.data, np.uint8).astype(int))
    return np.where(diff == 0, 1.0, np.where(np.abs(diff) == 32, -1.0, 0.0))


# ---- decoding: timing and assembly ----------------------------------------------------


@dataclass(frozen=True)
class _Hit:
    payload: int
    entry: _Entry
    shut_stmp: int | None  # STMP of the payload's first SHUT stream (the time base)


def _first_sample_time(hits: list[_Hit], spans: list[tuple[float, float]]) -> float:
    """GetGPMFSampleRate's ``firstsampletime`` (PRECISE flag, SHUT as time base)."""
    a, b = hits[0], hits[-1]
    if b.payload == 0:
        return 0.0  # the reference leaves it unset when only payload 0 has the stream
    startin, endout = spans[a.payload][0], spans[b.payload][1]
    tsmp0, tsmp1 = a.entry.number("TSMP"), b.entry.number("TSMP")
    start_samples = tsmp0 - a.entry.samples if tsmp0 is not None else 0
    end_samples = tsmp1 if tsmp1 is not None else sum(h.entry.samples for h in hits)
    rate = intercept = 0.0
    ts0, ts1 = a.entry.number("STMP") or 0, b.entry.number("STMP") or 0
    if ts0 and ts1 and endout > startin and ts1 != ts0:
        base = a.shut_stmp if a.shut_stmp is not None else ts0
        total = end_samples - b.entry.samples - start_samples
        approx = ((end_samples - start_samples) if end_samples > start_samples
                  else a.entry.samples) / (endout - startin)
        scale = 1e9  # find the STMP unit (ns..s) that matches the MP4 rate
        while scale >= 1:
            rate = total / ((ts1 - ts0) / scale)
            if rate * 0.9 < approx < rate * 1.1:
                break
            scale *= 0.1
        rate = rate if scale >= 1 else 0.0
        intercept = ((base - ts0) / scale) * rate
    if rate == 0.0:
        rate, intercept = _fit_rate(hits, spans)
    timo = b.entry.number("TIMO") or 0.0
    first = -intercept / rate - timo if rate > 0 else 0.0
    return first if math.isfinite(first) else 0.0


def _fit_rate(hits: list[_Hit], spans: list[tuple[float, float]]) -> tuple[float, float]:
    """Least-squares (cumulative samples vs payload end time): slope, intercept."""
    y = np.cumsum([h.entry.samples for h in hits]).astype(np.float64)
    x = np.array([spans[h.payload][1] for h in hits])
    dx = x - x.mean()
    bot = float((dx * dx).sum())
    if bot == 0.0:
        return 0.0, 0.0
    slope = float((dx * (y - y.mean())).sum()) / bot
    return slope, float(y.mean() - slope * x.mean())


def decode_payloads(payloads: Sequence[Payload], *, source: str = "<payloads>"
                    ) -> dict[str, SensorSeries]:
    """Every numeric stream in the payloads, keyed by FourCC (see module docstring)."""
    spans = [(p.start, p.start + p.duration) for p in payloads]
    hits: dict[str, list[_Hit]] = {}
    for i, p in enumerate(payloads):
        src = f"{source} payload {i}"
        entries = list(_entries(gpmf.parse(p.data, source=src), src))
        shut = next((e.number("STMP") for e in entries if e.klv.key == "SHUT"), None)
        for e in entries:
            hits.setdefault(e.klv.key, []).append(_Hit(i, e, shut))
    out = {}
    for key, hs in hits.items():
        s = _assemble(key, hs, spans)
        if s is not None:
            out[key] = s
    return out


def _assemble(key: str, hits: list[_Hit], spans) -> SensorSeries | None:
    chunks, times = [], []
    for h in hits:
        values = _scaled(h.entry)
        if values is None or not len(values):
            continue
        if chunks and values.shape[1] != chunks[0].shape[1]:
            log.warning("%s: %s has %d elements, earlier payloads %d; KLV skipped",
                        h.entry.source, key, values.shape[1], chunks[0].shape[1])
            continue
        t_in, t_out = spans[h.payload]
        n = len(values)
        chunks.append(values)
        times.append(t_in + np.arange(n) * (t_out - t_in) / n)
    if not chunks:
        return None
    # the reference times a stream by the first KLV FindNext meets in each payload
    firsts = list({h.payload: h for h in reversed(hits)}.values())[::-1]
    offset = _first_sample_time(firsts, spans)
    e = hits[0].entry
    return SensorSeries(key, _text(e, "STNM"), _units(e), np.concatenate(times) + offset,
                        np.concatenate(chunks), e.device)


def _string(k: KLV | None, source: str) -> str:
    """The first string of a text KLV, "" if absent or empty."""
    texts = gpmf.decode_strings(k, source=source) if k is not None and k.type in "cu" else ()
    return texts[0] if texts else ""


def _text(e: _Entry, key: str) -> str:
    k = e.meta.get(key)
    return ",".join(gpmf.decode_strings(k, source=e.source)) if k and k.type in "cu" else ""


def _units(e: _Entry) -> str:
    return _text(e, "SIUN") or _text(e, "UNIT")


# ---- encoding -----------------------------------------------------------------------


@dataclass(frozen=True)
class WireFormat:
    """How a FourCC is stored: type char, SCAL (one or per element) and defaults."""

    type: str
    scale: tuple[float, ...] = ()  # empty: no SCAL (scale 1)
    elements: int = 0  # 0: any
    name: str = ""
    units: str = ""
    units_key: str = "SIUN"


# GoPro's usual choices (HERO8/MAX files); GYRO uses the MAX's 939 (±34.9 rad/s).
WIRE_FORMATS = {
    "ACCL": WireFormat("s", (418,), 3, "Accelerometer", "m/s²"),
    "GYRO": WireFormat("s", (939,), 3, "Gyroscope", "rad/s"),
    "MAGN": WireFormat("s", (1,), 0, "Magnetometer", "µT"),
    "CORI": WireFormat("s", (32767,), 4, "CameraOrientation"),
    "IORI": WireFormat("s", (32767,), 4, "ImageOrientation"),
    "GRAV": WireFormat("s", (32767,), 3, "Gravity Vector"),
    "GPS5": WireFormat("l", (1e7, 1e7, 1000, 1000, 100), 5,
                       "GPS (Lat., Long., Alt., 2D speed, 3D speed)", "deg,deg,m,m/s,m/s", "UNIT"),
}
FLOAT_FORMAT = WireFormat("f")
ORIO = "ZXY"  # GoPro's output order (that of the HERO5), written with ORIN
MUX_TIME_BASE = Fraction(1, 90000)  # payload boundaries are quantised to this clock
STMP_EPOCH_US = 1_000_000  # STMP 0 means "no timestamp" to the reference; start at 1 s


def encode_payloads(series: Sequence[SensorSeries], *, duration: float,
                    payload_seconds: float = 1.0, device_name: str = "playful synth",
                    orin: str | None = None) -> list[Payload]:
    """Split series into payloads by time: DEVC > DVID, DVNM, STRM per series.

    Each STRM holds STMP, TSMP, STNM, SIUN/UNIT, SCAL, (TIMO), (ORIN/ORIO for
    ACCL/GYRO), then the samples. ``values`` are what a reader should get back
    (ORIN only changes the stored order). Times round-trip exactly when every
    payload holds a whole, evenly spaced number of samples (e.g. 200 Hz in 1 s
    payloads, 29.97 fps in 1.001 s ones); otherwise by up to a sample period,
    which is logged. Values round-trip to within half a SCAL step.
    """
    if duration <= 0 or payload_seconds <= 0:
        raise ValueError(f"duration {duration} and payload_seconds {payload_seconds} "
                         "must be positive")
    fourccs = [s.fourcc for s in series]
    if len(set(fourccs)) != len(fourccs):
        raise ValueError(f"each FourCC may be given once, got {fourccs}")
    bounds = _payload_bounds(duration, payload_seconds)
    plans = _align_to_shutter([_plan(s, bounds, orin) for s in series])
    payloads = []
    for j in range(len(bounds) - 1):
        strms = [_encode_strm(p, j) for p in plans if p.counts[j]]
        devc = gpmf.encode_nest("DEVC", [gpmf.encode_numeric("DVID", "L", 1),
                                         gpmf.encode_string("DVNM", device_name), *strms])
        payloads.append(Payload(bounds[j], bounds[j + 1] - bounds[j], devc))
    _check_round_trip(series, payloads)
    return payloads


def _payload_bounds(duration: float, payload_seconds: float) -> list[float]:
    tb = MUX_TIME_BASE
    end = round(duration / tb)
    if end < 1:
        raise ValueError(f"duration {duration} s is shorter than one {tb} s tick")
    count = math.ceil(float(end * tb) / payload_seconds - 1e-9)
    ticks = [round(j * payload_seconds / tb) for j in range(count)]
    return [float(t * tb) for t in ticks + [end]]


@dataclass(frozen=True)
class _Plan:
    series: SensorSeries
    wire: WireFormat
    raw: np.ndarray  # (N, k) wire values in stored (ORIN) order
    starts: np.ndarray  # (payloads + 1,) sample index where each payload begins
    counts: np.ndarray  # samples per payload
    timo: float
    orin: str | None


def _plan(s: SensorSeries, bounds: list[float], orin: str | None) -> _Plan:
    wire = WIRE_FORMATS.get(s.fourcc, FLOAT_FORMAT)
    values = np.asarray(s.values, dtype=np.float64).reshape(len(s.times), -1)
    if wire.elements and values.shape[1] != wire.elements:
        raise ValueError(f"{s.fourcc}: {values.shape[1]} elements per sample, expected "
                         f"{wire.elements}")
    times = np.asarray(s.times, dtype=np.float64)
    if len(times) > 1 and np.any(np.diff(times) < 0):
        raise ValueError(f"{s.fourcc}: sample times are not sorted")
    use_orin = orin if s.fourcc in ("ACCL", "GYRO") else None
    if use_orin is not None:
        m = _orin_matrix(use_orin)
        values = values @ m  # stored = M.T @ out for a signed permutation M
    starts = np.searchsorted(times, bounds[:-1], side="left")
    starts[0] = 0
    starts = np.append(starts, len(times))
    counts = np.diff(starts)
    lead = [times[a] - bounds[j] for j, a in enumerate(starts[:-1]) if counts[j]]
    offset = float(np.median(lead)) if lead else 0.0
    return _Plan(s, wire, _to_wire(s.fourcc, values, wire), starts, counts, -offset,
                 use_orin)


def _stmp(p: _Plan, j: int) -> int:
    return STMP_EPOCH_US + round(p.series.times[p.starts[j]] * 1e6)


def _align_to_shutter(plans: list[_Plan]) -> list[_Plan]:
    """Fold the reader's SHUT time base into TIMO so offsets survive a SHUT stream."""
    shut = next((p for p in plans if p.series.fourcc == "SHUT"), None)
    if shut is None:
        return plans
    out = []
    for p in plans:
        j = int(np.argmax(p.counts > 0))
        if p is not shut and p.counts.any() and shut.counts[j]:
            p = replace(p, timo=p.timo + (_stmp(p, j) - _stmp(shut, j)) / 1e6)
        out.append(p)
    return out


def _orin_matrix(orin: str) -> np.ndarray:
    if len(orin) != 3 or sorted(orin.upper()) != sorted(ORIO):
        raise ValueError(f"orin {orin!r} must order the letters X, Y, Z (lower case = "
                         "negated), e.g. 'YxZ'")
    diff = np.subtract.outer(np.frombuffer(ORIO.encode(), np.uint8).astype(int),
                             np.frombuffer(orin.encode(), np.uint8).astype(int))
    return np.where(diff == 0, 1.0, np.where(np.abs(diff) == 32, -1.0, 0.0))


def _to_wire(fourcc: str, values: np.ndarray, wire: WireFormat) -> np.ndarray:
    if not wire.scale:
        return values.astype(np.float32)
    scaled = np.rint(values * np.asarray(wire.scale, dtype=np.float64))
    info = np.iinfo({"s": np.int16, "l": np.int32}[wire.type])
    if scaled.size and (scaled.min() < info.min or scaled.max() > info.max):
        bound = info.max / max(wire.scale)
        raise ValueError(f"{fourcc}: values up to {np.abs(values).max():.4g} exceed what "
                         f"type {wire.type!r} with SCAL {wire.scale} can hold (~{bound:.4g})")
    return scaled


def _encode_strm(p: _Plan, j: int) -> bytes:
    s, w = p.series, p.wire
    a, b = p.starts[j], p.starts[j + 1]
    klvs = [gpmf.encode_numeric("STMP", "J", _stmp(p, j)),
            gpmf.encode_numeric("TSMP", "L", int(b))]
    if s.name or w.name:
        klvs.append(gpmf.encode_string("STNM", s.name or w.name))
    units = (s.units or w.units).split(",")
    if any(units):
        enc = "c" if all(_latin1(u) for u in units) else "u"
        klvs.append(gpmf.encode_string(w.units_key, units[0], enc) if len(units) == 1
                    else gpmf.encode_strings(w.units_key, units, enc))
    if w.scale:
        klvs.append(gpmf.encode_numeric("SCAL", "l" if max(w.scale) > 32767 else "s",
                                        np.asarray(w.scale).reshape(-1, 1)))
    if abs(p.timo) > 5e-7:
        klvs.append(gpmf.encode_numeric("TIMO", "f", p.timo))
    if p.orin:
        klvs += [gpmf.encode_string("ORIN", p.orin), gpmf.encode_string("ORIO", ORIO)]
    klvs.append(gpmf.encode_numeric(s.fourcc, w.type, p.raw[a:b]))
    return gpmf.encode_nest("STRM", klvs)


def _latin1(text: str) -> bool:
    try:
        text.encode("latin-1")
    except UnicodeEncodeError:
        return False
    return True


def _check_round_trip(series: Sequence[SensorSeries], payloads: list[Payload]) -> None:
    """Log when the wire timing cannot reproduce the given sample times."""
    decoded = decode_payloads(payloads, source="<encoded payloads>")
    for s in series:
        d = decoded.get(s.fourcc)
        if d is None or len(d.times) != len(s.times) or len(s.times) < 2:
            continue
        err = float(np.abs(d.times - s.times).max())
        period = float(np.median(np.diff(s.times)))
        if err > 0.5 * period:
            log.warning("%s: payload timing reproduces sample times only to %.4f s (sample "
                        "period %.4f s); use payload_seconds holding a whole number of "
                        "samples", s.fourcc, err, period)


def add_gpmd_stream(container):
    """Add a GoPro telemetry data stream to an MP4 OutputContainer.

    ffmpeg's mov muxer stores codec ``bin_data`` as sample entry 'gpmd' with an
    'hdlr' of type 'meta'; the handler name comes from the stream metadata. Add it
    as the last stream: gpmf-parser applies the edit list of the track after the
    gpmd one to the gpmd times (an AAC track there shifts them by its priming delay).
    """
    stream = container.add_data_stream("bin_data")
    stream.metadata["handler_name"] = HANDLER_NAME
    stream.time_base = MUX_TIME_BASE
    return stream


def mux_payloads(container, stream, payloads: Sequence[Payload]) -> None:
    """Mux payloads as packets of ``stream``; ffmpeg interleaves them with video."""
    for p in payloads:
        packet = av.Packet(p.data)
        packet.stream = stream
        packet.time_base = MUX_TIME_BASE
        packet.pts = packet.dts = round(p.start / MUX_TIME_BASE)
        packet.duration = round(p.duration / MUX_TIME_BASE)
        container.mux(packet)
