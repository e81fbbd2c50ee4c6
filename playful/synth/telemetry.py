"""The synthetic camera's telemetry: an Episode's true motion as GoPro sensor series.

ACCL and GYRO go out in GoPro's IMU axes and order, CORI as GoPro's
world-to-camera quaternion relative to the first frame, GRAV as the gravity
direction in the OpenCV camera frame: exactly the conventions a real camera uses,
as written down in ``playful.gopro.camera_axes``. A reader that handles real
GoPro files therefore handles these, and the tests check both against the truth.
"""

from __future__ import annotations

from fractions import Fraction


from playful.gopro.camera_axes import cori_from_world_from_camera, opencv_to_imu
from playful.gopro.telemetry import SensorSeries
from playful.synth.imu import frame_orientation_relative_to_start, gravity_in_camera
from playful.synth.motion import Episode

DEVICE = "playful synth"


def episode_series(episode: Episode) -> list[SensorSeries]:
    """ACCL and GYRO at the IMU rate; CORI and GRAV once per video frame."""
    cori = cori_from_world_from_camera(frame_orientation_relative_to_start(episode))
    return [
        SensorSeries("ACCL", "Accelerometer", "m/s²", episode.imu_times, opencv_to_imu(episode.accel), DEVICE),
        SensorSeries("GYRO", "Gyroscope", "rad/s", episode.imu_times, opencv_to_imu(episode.gyro), DEVICE),
        SensorSeries("CORI", "CameraOrientation", "", episode.times, cori, DEVICE),
        SensorSeries("GRAV", "Gravity Vector", "", episode.times, gravity_in_camera(episode), DEVICE),
    ]


def shift_series(series: list[SensorSeries], start: float, duration: float) -> list[SensorSeries]:
    """The samples in [start, start + duration), re-timed to start at 0 (one chapter).

    A small tolerance keeps a sample that sits exactly on a chapter boundary in
    the chapter that starts there, despite float rounding of i / fps.
    """
    eps = 1e-9
    out = []
    for s in series:
        keep = (s.times >= start - eps) & (s.times < start + duration - eps)
        out.append(SensorSeries(s.fourcc, s.name, s.units, s.times[keep] - start, s.values[keep], s.device))
    return out


def payload_seconds(fps: Fraction, imu_rate: float) -> float:
    """Payload length holding whole numbers of frames and IMU samples, so all times round-trip exactly.

    GPMF spreads a payload's samples evenly over its time span, so a payload
    must hold a whole number of each stream's samples: 1 s at 10 fps and 200 Hz,
    5.005 s at 29.97 fps and 200 Hz (150 frames, 1001 samples). Where no span of
    up to 10 frame-second multiples fits both, frames win (IMU times then
    carry up to a sample period of error, as on real cameras).
    """
    frames = max(1, round(fps))
    rate = Fraction(imu_rate).limit_denominator(1000)
    for k in range(1, 11):
        span = Fraction(k * frames) / fps
        if (span * rate).denominator == 1:
            return float(span)
    return float(Fraction(frames) / fps)
