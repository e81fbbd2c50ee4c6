"""Per-frame telemetry features: a recording's gpmd streams on one timeline, summarised per kept frame.

Conventions (those of ``playful.gopro.camera_axes``; camera frame = OpenCV camera
frame, x right, y down, z forward):

* ``imu_orientation`` (qx, qy, qz, qw): camera-to-world rotation from CORI, the
  world being the camera frame at capture start (CORI starts at identity).
* ``gravity``: unit vector pointing along gravity (down) in the camera frame:
  about (0, 1, 0) when upright. From GRAV; without it (older cameras, e.g. the
  HERO5 of karma.mp4), -ACCL/|ACCL| averaged over ``GRAVITY_WINDOW`` seconds
  centred on the frame: a low-pass that sustained acceleration tilts (1.6° mean,
  6.7° max against GRAV on max-heromode.mp4).
* ``gyro_*``: body angular rate in rad/s; ``accel_*``: specific force in m/s²
  (at rest +9.8 along "up", i.e. cv y = -9.8 when upright); both in the camera frame.
* Times are seconds from the recording start. Frame t's IMU interval is
  [time_t, time_{t+1}); the last frame's is [time_t, time_t + median spacing).
  ``std`` is the population standard deviation; ``imu_samples`` counts GYRO
  samples (ACCL where there is no GYRO). An interval without samples, or a frame
  more than ``IMU_EDGE_S`` (50 ms) outside the stream's span, gives NaN (0 samples).
* CORI and GRAV are per-video-frame streams: SLERP (CORI) or normalised linear
  interpolation (GRAV) between the two samples around the frame time, if they
  are at most 2 median sample periods apart. Otherwise (beyond either end, or in
  a gap such as a chapter without telemetry) a frame within half a period of a
  sample takes that sample, and any other frame gets NaN.

Chapters: each chapter's stream times start at that chapter; its offset on the
recording timeline is added. CORI is assumed to continue across chapters (GoPro:
"no data is flushed between video chapters", gpmf-parser issue #107; the synthetic
world does the same). Unverified on real chaptered files, so a chapter whose CORI
restarts at identity is logged.
"""

from __future__ import annotations

import logging
import os
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from playful.geometry import quat_conjugate, quat_multiply, quat_slerp
from playful.gopro import gpmf
from playful.gopro.camera_axes import (
    cori_to_world_from_camera,
    grav_to_opencv,
    imu_to_opencv,
)
from playful.gopro.gpmf import GPMFError
from playful.gopro.telemetry import Telemetry, read_telemetry

log = logging.getLogger(__name__)

__all__ = [
    "GRAVITY_WINDOW",
    "FrameTelemetry",
    "JoinedTelemetry",
    "Stream",
    "camera_model",
    "frame_features",
    "recording_telemetry",
]

GRAVITY_WINDOW = 1.0  # s, the ACCL average that stands in for GRAV
EPS = 1e-6  # s: float rounding of times; far below any IMU sample period
# s: a frame this close outside an IMU stream's span still takes its samples. A file without STMP
# times its IMU by a fitted line, good to a few tens of ms: karma.mp4's first sample lands 12 ms
# after its first frame, and the video's own motion puts it 0.03-0.06 s earlier
# (tests/ingest/vo/test_real_gopro.py)
IMU_EDGE_S = 0.05
RESTART_DEG = 5.0  # a jump this big across a chapter boundary, onto identity, is a restart
IDENTITY_DEG = 3.0  # CORI starts near, not exactly at, identity (max-heromode: 1.5°)
UDTA_GPMF_MAX = 1 << 20  # bytes: the udta GPMF box holds settings, a few hundred bytes


@dataclass(frozen=True)
class Stream:
    times: np.ndarray  # (N,) float64 s from the recording start, sorted
    values: np.ndarray  # (N, k) float64 in this module's conventions


@dataclass(frozen=True)
class JoinedTelemetry:
    """All chapters of one recording on one timeline, already in the OpenCV camera frame."""

    sources: tuple[str, ...]  # chapters that had a gpmd track
    accel: Stream | None  # (N, 3) m/s² specific force
    gyro: Stream | None  # (N, 3) rad/s
    orientation: Stream | None  # (N, 4) xyzw camera-to-world, from CORI
    gravity: Stream | None  # (N, 3) unit, from GRAV
    camera_model: str | None


@dataclass(frozen=True)
class FrameTelemetry:
    imu_orientation: np.ndarray  # (M, 4) xyzw camera-to-world from CORI, NaN if absent
    gravity: np.ndarray  # (M, 3) unit gravity direction, camera frame, NaN if absent
    gyro_mean: np.ndarray  # (M, 3) rad/s over the frame's interval
    gyro_std: np.ndarray  # (M, 3)
    accel_mean: np.ndarray  # (M, 3) m/s² over the interval
    accel_std: np.ndarray  # (M, 3)
    imu_samples: np.ndarray  # (M,) int64
    camera_model: str | None


# ---- joining chapters -----------------------------------------------------------------

# FourCC -> (elements, conversion to this module's conventions)
_STREAMS: dict[str, tuple[int, Callable[[np.ndarray], np.ndarray]]] = {
    "ACCL": (3, imu_to_opencv), "GYRO": (3, imu_to_opencv),
    "CORI": (4, cori_to_world_from_camera), "GRAV": (3, grav_to_opencv)}


def recording_telemetry(paths: Sequence[Path], chapter_offsets: Sequence[float]
                        ) -> JoinedTelemetry | None:
    """Read every chapter's gpmd track and join them; None if no chapter has one.

    ``chapter_offsets[i]`` is chapter i's start on the recording timeline (s).
    Errors of :func:`read_telemetry` (TelemetryFileError, GPMFError) name the file
    and are not caught: the caller records them.
    """
    paths = [Path(p) for p in paths]
    offsets = np.asarray(chapter_offsets, dtype=np.float64)
    if offsets.shape != (len(paths),) or not np.all(np.isfinite(offsets)) or np.any(np.diff(offsets) < 0):
        raise ValueError(f"{paths[0] if paths else '<no paths>'}: chapter_offsets {list(offsets)} "
                         f"must be {len(paths)} finite, non-decreasing start times")
    chapters = [(p, off, read_telemetry(p)) for p, off in zip(paths, offsets)]
    present = [(p, off, t) for p, off, t in chapters if t is not None]
    if not present:
        return None
    missing = [p.name for p, _, t in chapters if t is None]
    if missing:
        log.warning("%s: chapters without telemetry: %s; their frames get NaN", paths[0],
                    ", ".join(missing))
    joined = {key: _join(present, key) for key in _STREAMS}
    _check_cori_restarts(present)
    first_path, _, first = present[0]
    return JoinedTelemetry(tuple(str(p) for p, _, _ in present), joined["ACCL"], joined["GYRO"],
                           joined["CORI"], joined["GRAV"], camera_model(first_path, first))


def _join(present: list[tuple[Path, float, Telemetry]], key: str) -> Stream | None:
    elements, convert = _STREAMS[key]
    times, values = [], []
    for path, offset, tel in present:
        s = tel.series.get(key)
        if s is None or not len(s.times):
            continue
        if s.values.shape[1] != elements:
            log.warning("%s: %s has %d elements, expected %d; stream skipped", path, key,
                        s.values.shape[1], elements)
            continue
        v = convert(s.values)
        ok = np.all(np.isfinite(v), axis=1) & np.isfinite(s.times)
        if not ok.all():  # corrupt or zero-length samples (a zero quaternion normalises to NaN)
            log.warning("%s: %d non-finite %s samples dropped", path, int((~ok).sum()), key)
        times.append(s.times[ok] + offset)
        values.append(v[ok])
    if not times:
        return None
    t = np.concatenate(times)
    order = np.argsort(t, kind="stable")
    return Stream(t[order], np.concatenate(values)[order])


def _check_cori_restarts(present: list[tuple[Path, float, Telemetry]]) -> None:
    """Log chapters whose CORI starts at identity although the previous one ended rotated."""
    last = None
    for path, _, tel in present:
        s = tel.series.get("CORI")
        if s is None or not len(s.values) or s.values.shape[1] != 4:
            continue
        q = cori_to_world_from_camera(s.values[[0, -1]])
        if last is not None and _angle_deg(q[0], np.array([0, 0, 0, 1.0])) < IDENTITY_DEG \
                and _angle_deg(last, q[0]) > RESTART_DEG:
            log.warning("%s: CORI restarts at identity in this chapter; imu_orientation from "
                        "here on is relative to this chapter's start", path)
        last = q[1]


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    d = quat_multiply(quat_conjugate(a), b)
    return float(np.degrees(2 * np.arctan2(np.linalg.norm(d[:3]), abs(d[3]))))


# ---- camera model ---------------------------------------------------------------------


def camera_model(path: Path, telemetry: Telemetry) -> str | None:
    """MINF (model string, in the MP4's udta GPMF box), else the gpmd track's first DVNM.

    HERO5-7 write the generic DVNM "Camera" and no MINF; that string is returned as is.
    """
    return _udta_minf(Path(path)) or telemetry.device_name or None


def _udta_minf(path: Path) -> str | None:
    """MINF from moov/udta/GPMF ("Global Settings"); None if absent or unreadable."""
    try:
        with open(path, "rb") as f:
            end = f.seek(0, os.SEEK_END)
            span = (0, end)
            for box in (b"moov", b"udta", b"GPMF"):
                span = next((s for t, s in _boxes(f, *span) if t == box), None)
                if span is None:
                    return None
            if span[1] - span[0] > UDTA_GPMF_MAX:
                return None
            f.seek(span[0])
            data = f.read(span[1] - span[0])
        for devc in gpmf.parse(data, source=f"{path} udta GPMF"):
            k = devc.find("MINF")
            if k is not None and k.type in "cu":
                texts = gpmf.decode_strings(k, source=f"{path} udta GPMF")
                return texts[0] if texts and texts[0] else None
    except (OSError, GPMFError) as err:
        log.warning("%s: udta GPMF unreadable (%s); camera model from DVNM", path, err)
    return None


def _boxes(f, start: int, end: int):
    """(type, (payload start, payload end)) of the MP4 boxes in [start, end); stops at a bad header."""
    pos = start
    while pos + 8 <= end:
        f.seek(pos)
        size, kind = struct.unpack(">I4s", f.read(8))
        head = 8
        if size == 1:  # 64-bit size follows
            size, head = struct.unpack(">Q", f.read(8))[0], 16
        elif size == 0:  # box runs to the end of its parent
            size = end - pos
        if size < head or pos + size > end:
            return
        yield kind, (pos + head, pos + size)
        pos += size


# ---- per-frame features ---------------------------------------------------------------


def frame_features(joined: JoinedTelemetry, frame_times: np.ndarray) -> FrameTelemetry:
    """Features of the kept frames at ``frame_times`` (M,), s from the recording start, sorted."""
    t = np.asarray(frame_times, dtype=np.float64)
    if t.ndim != 1 or not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise ValueError(f"{joined.sources[0] if joined.sources else 'telemetry'}: frame_times "
                         "must be a 1-D, finite, sorted array of seconds")
    starts, ends = frame_intervals(t)
    gyro_mean, gyro_std, n_gyro = frame_stats(joined.gyro, starts, ends)
    accel_mean, accel_std, n_accel = frame_stats(joined.accel, starts, ends)
    if joined.gravity is not None:
        gravity = sample(joined.gravity, t, _nlerp)
    else:
        gravity = gravity_from_accel(joined.accel, t)
    return FrameTelemetry(
        imu_orientation=sample(joined.orientation, t, quat_slerp, width=4),
        gravity=gravity, gyro_mean=gyro_mean, gyro_std=gyro_std,
        accel_mean=accel_mean, accel_std=accel_std,
        imu_samples=n_gyro if joined.gyro is not None else n_accel,
        camera_model=joined.camera_model)


def frame_stats(stream: Stream | None, starts: np.ndarray, ends: np.ndarray):
    """:func:`interval_stats`, with NaN and 0 samples for frames outside the stream's span."""
    mean, std, n = interval_stats(stream, starts, ends)
    if stream is not None and len(stream.times):
        out = outside_span(stream, starts)
        mean[out], std[out], n[out] = np.nan, np.nan, 0
    return mean, std, n


def outside_span(stream: Stream, t: np.ndarray) -> np.ndarray:
    """(M,) bool: t more than ``IMU_EDGE_S`` (or half a sample period, if longer) before the first
    or after the last sample."""
    times = stream.times
    half = float(np.median(np.diff(times))) / 2 if len(times) > 1 else 0.0
    slack = max(half, IMU_EDGE_S)
    return (t < times[0] - slack - EPS) | (t > times[-1] + slack + EPS)


def frame_intervals(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[start, end) per frame: to the next frame; the last spans the median spacing (a lone frame: empty)."""
    spacing = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    return t, np.append(t[1:], t[-1:] + spacing)


def interval_stats(stream: Stream | None, starts: np.ndarray, ends: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(M, k) mean, (M, k) population std and (M,) count of the samples in each [start, end)."""
    m = len(starts)
    if stream is None:
        nan = np.full((m, 3), np.nan)
        return nan, nan.copy(), np.zeros(m, dtype=np.int64)
    # EPS: a sample at exactly a frame time belongs to that frame despite float rounding
    i0 = np.searchsorted(stream.times, starts - EPS)
    i1 = np.maximum(np.searchsorted(stream.times, ends - EPS), i0)
    n = (i1 - i0).astype(np.int64)
    centre = stream.values.mean(axis=0)  # centred sums keep the variance accurate
    v = stream.values - centre
    zero = np.zeros((1, v.shape[1]))
    s1 = np.concatenate([zero, np.cumsum(v, axis=0)])
    s2 = np.concatenate([zero, np.cumsum(v * v, axis=0)])
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (s1[i1] - s1[i0]) / n[:, None]
        var = (s2[i1] - s2[i0]) / n[:, None] - mean ** 2
    return mean + centre, np.sqrt(np.maximum(var, 0.0)), n


def sample(stream: Stream | None, t: np.ndarray, interp, *, width: int = 3,
           period: float | None = None) -> np.ndarray:
    """(M, k) values of a per-frame stream at times ``t`` (see the module docstring); NaN outside.

    ``period`` (the stream's median sample spacing, :func:`sample_period`) can be
    given by callers that sample one time at a time, so it is not recomputed.
    """
    if stream is None or not len(stream.times):
        return np.full((len(t), width), np.nan)
    times, n = stream.times, len(stream.times)
    period = sample_period(stream) if period is None else period
    hi = np.searchsorted(times, t, side="right")  # first sample after t
    lo, hi_c = np.clip(hi - 1, 0, n - 1), np.clip(hi, 0, n - 1)
    d_lo = np.where(hi > 0, t - times[lo], np.inf)
    d_hi = np.where(hi < n, times[hi_c] - t, np.inf)
    gap = d_lo + d_hi  # inf beyond either end
    bracketed = gap <= 2 * period + EPS
    near = np.minimum(d_lo, d_hi) <= period / 2 + EPS  # ends, and either side of a gap
    nearest = np.where(d_lo <= d_hi, lo, hi_c)
    a, b = np.where(bracketed, lo, nearest), np.where(bracketed, hi_c, nearest)
    u = np.where(bracketed & (gap > 0), d_lo / np.where(bracketed & (gap > 0), gap, 1.0), 0.0)
    out = interp(stream.values[a], stream.values[b], u)
    out[~(bracketed | near)] = np.nan
    return out


def sample_period(stream: Stream) -> float:
    return float(np.median(np.diff(stream.times))) if len(stream.times) > 1 else 0.0


def _nlerp(a: np.ndarray, b: np.ndarray, u: np.ndarray) -> np.ndarray:
    v = a + (b - a) * u[:, None]
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def gravity_from_accel(accel: Stream | None, t: np.ndarray) -> np.ndarray:
    """(M, 3) -ACCL/|ACCL| averaged over GRAVITY_WINDOW around each t; NaN outside ACCL's span."""
    if accel is None or not len(accel.times):
        return np.full((len(t), 3), np.nan)
    mean, _, n = interval_stats(accel, t - GRAVITY_WINDOW / 2, t + GRAVITY_WINDOW / 2)
    norm = np.linalg.norm(mean, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        g = -mean / norm
    g[outside_span(accel, t) | (n == 0) | (norm[:, 0] < 1.0)] = np.nan  # < 1 m/s²: free fall, no direction
    return g
