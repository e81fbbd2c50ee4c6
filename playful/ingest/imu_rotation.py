"""IMU rotations for VO from the joined gpmd telemetry: CORI (else integrated GYRO), or CORI x IORI for
stabilised video (the orientation of the image)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from playful.geometry import (matrix_to_quat, quat_conjugate, quat_multiply, quat_normalize, quat_slerp, quat_to_matrix,
                              rotvec_to_matrix, wxyz_to_xyzw)
from playful.gopro.telemetry import read_telemetry
from playful.ingest.frame_telemetry import IMU_EDGE_S, Stream, sample, sample_period

__all__ = ["image_orientation", "imu_rotation_source"]


def image_orientation(paths, chapter_offsets, joined):
    """The orientation of the *stabilised image*, CORI ⊗ IORI, as a camera-to-world Stream; None without IORI.

    With HyperSmooth (or any in-camera stabilisation) the picture does not turn with
    the body: GoPro writes IORI, the image orientation relative to the body, and the
    image follows CORI ⊗ IORI (``camera_axes``). On max-heromode.mp4, VO without IMU
    gives rotation deltas within 0.1° (median) of CORI ⊗ IORI but 1.6° off CORI alone
    (whose deltas are 1.7°): the image is stabilised. IORI is read like CORI
    (``w, x, y, z``, vector part in OpenCV camera axes).
    """
    if joined is None or joined.orientation is None or len(joined.orientation.times) < 2:
        return None
    times, values = [], []
    for path, offset in zip(paths, chapter_offsets):
        tel = read_telemetry(path)
        s = None if tel is None else tel.series.get("IORI")
        if s is None or not len(s.times) or s.values.shape[1] != 4:
            continue
        v = np.asarray(s.values, dtype=np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            v = v / np.linalg.norm(v, axis=1, keepdims=True)
        ok = np.all(np.isfinite(v), axis=1) & np.isfinite(s.times)
        times.append(s.times[ok] + offset)
        values.append(wxyz_to_xyzw(v[ok]))
    if not times or not sum(len(t) for t in times):
        return None
    t = np.concatenate(times)
    order = np.argsort(t, kind="stable")
    iori = Stream(t[order], np.concatenate(values)[order])
    at = sample(iori, joined.orientation.times, quat_slerp, width=4)
    ok = np.all(np.isfinite(at), axis=1)
    if ok.sum() < 2:
        return None
    # camera-to-world of the image: conj(CORI ⊗ IORI) = conj(IORI) ⊗ conj(CORI)
    q = quat_normalize(quat_multiply(quat_conjugate(at[ok]), joined.orientation.values[ok]))
    return Stream(joined.orientation.times[ok], q)


def imu_rotation_source(joined, image=None) -> Callable[[float], np.ndarray | None] | None:
    """``rot(t) -> (3, 3)`` camera-to-world from CORI (else integrated GYRO), or None without either.

    ``joined`` is a ``frame_telemetry.JoinedTelemetry`` (already in the OpenCV camera
    frame, CORI conjugated to camera-to-world); ``image``, from :func:`image_orientation`,
    replaces CORI for stabilised video. GYRO integration:
    ``R(t + dt) = R(t) @ exp([w dt]x)`` with w the body rate in camera axes, from
    ``frame_telemetry.IMU_EDGE_S`` before the first sample to as long after the last.
    """
    if joined is None:
        return None
    stream = image if image is not None else joined.orientation
    if stream is None or len(stream.times) < 2:
        gyro = joined.gyro
        if gyro is None or len(gyro.times) < 2:
            return None
        # reach IMU_EDGE_S past both ends, turning at the end rates (the IMU's timing is a fit)
        period = sample_period(gyro)
        k = int(np.ceil(IMU_EDGE_S / period)) if period > 0 else 0
        times = np.concatenate([gyro.times[0] - period * np.arange(k, 0, -1), gyro.times,
                                gyro.times[-1] + period * np.arange(1, k + 1)])
        rates = np.concatenate([np.repeat(gyro.values[:1], k, 0), gyro.values, np.repeat(gyro.values[-1:], k, 0)])
        dt = np.diff(times)
        w = 0.5 * (rates[:-1] + rates[1:])
        steps = rotvec_to_matrix(w * dt[:, None])
        R = np.empty((len(times), 3, 3))
        R[0] = np.eye(3)
        for i in range(len(dt)):
            R[i + 1] = R[i] @ steps[i]
        stream = Stream(times, matrix_to_quat(R))

    period = sample_period(stream)

    def rot(t: float) -> np.ndarray | None:
        q = sample(stream, np.array([t], dtype=np.float64), quat_slerp, width=4, period=period)[0]
        return quat_to_matrix(q) if np.all(np.isfinite(q)) else None

    return rot
