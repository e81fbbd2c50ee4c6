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

One exception to the reference: a final payload that holds far fewer samples than
its MP4 duration implies (a recording stopped early in it, while the container
gives it the usual 1.001 s) is given the span its samples fill at the rate of the
earlier payloads, for its sample times and for the first-sample fit.

Writing lives in ``playful.gopro.gpmd_writer``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import av
import numpy as np

from playful.gopro import gpmf
from playful.gopro.gpmf import GPMFError, KLV

log = logging.getLogger(__name__)

__all__ = [
    "SensorSeries", "Payload", "Telemetry", "TelemetryFileError", "read_gpmd_payloads",
    "decode_payloads", "read_telemetry", "find_gpmd_stream", "HANDLER_NAME",
]

HANDLER_NAME = "GoPro MET"
SHORT_PAYLOAD = 0.8  # the last payload holds fewer samples than this fraction of its span at the stream's rate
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
    spans = _trim_short_last_span(key, hits, spans)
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


def _trim_short_last_span(key: str, hits: list[_Hit], spans: list[tuple[float, float]]
                          ) -> list[tuple[float, float]]:
    """``spans`` with the final payload's end moved to where its samples end at the stream's rate,
    when it holds far fewer than its MP4 duration implies.

    A camera gives the last payload the usual duration (1.001 s on a HERO5) even when the
    recording stopped a few frames into it. The reference spreads those samples over that
    span (``karma.mp4``'s last 70 ms of GYRO would cover a second, past the video's end), and
    the stretched end also tilts the fitted line the stream's first-sample time comes from:
    on ``karma.mp4`` by 0.15 s. The video's own motion sides with the cut span
    (``tests/ingest/vo/test_real_gopro.py``). The rate is that of the earlier payloads.
    """
    last = len(spans) - 1
    counts = {}
    for h in hits:
        counts[h.payload] = counts.get(h.payload, 0) + h.entry.samples
    n = counts.get(last, 0)
    before = [p for p in counts if p != last]
    span_before = sum(spans[p][1] - spans[p][0] for p in before)
    n_before = sum(counts[p] for p in before)
    if not n or not n_before or span_before <= 0:
        return spans
    rate = n_before / span_before
    t_in, t_out = spans[last]
    if n >= SHORT_PAYLOAD * rate * (t_out - t_in):
        return spans
    log.debug("%s: last payload holds %d samples, %.3f s at %.4g Hz of its %.3f s: its span is cut there",
              key, n, n / rate, rate, t_out - t_in)
    return spans[:last] + [(t_in, t_in + n / rate)]


def _string(k: KLV | None, source: str) -> str:
    """The first string of a text KLV, "" if absent or empty."""
    texts = gpmf.decode_strings(k, source=source) if k is not None and k.type in "cu" else ()
    return texts[0] if texts else ""


def _text(e: _Entry, key: str) -> str:
    k = e.meta.get(key)
    return ",".join(gpmf.decode_strings(k, source=e.source)) if k and k.type in "cu" else ""


def _units(e: _Entry) -> str:
    return _text(e, "SIUN") or _text(e, "UNIT")
