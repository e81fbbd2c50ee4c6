"""Writing GoPro telemetry: sensor series -> GPMF payloads -> a gpmd track in an MP4.

:func:`encode_payloads` splits series into ~1 s payloads with GoPro's usual wire
types and scales; :func:`add_gpmd_stream` + :func:`mux_payloads` put them in an
MP4 beside a video stream. What this writes, ``playful.gopro.telemetry`` and
GoPro's reference parser read back (tests/gopro/test_gpmd_writer.py).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from fractions import Fraction
from typing import Sequence

import av
import numpy as np

from playful.gopro import gpmf
from playful.gopro.telemetry import HANDLER_NAME, Payload, SensorSeries, decode_payloads

log = logging.getLogger(__name__)

__all__ = ["WIRE_FORMATS", "MUX_TIME_BASE", "STMP_EPOCH_US", "encode_payloads", "add_gpmd_stream", "mux_payloads"]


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
