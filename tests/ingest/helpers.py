"""Shared builders for the ingest tests: small MP4s with a gpmd track, made-up IMU series, synthetic play videos."""

from __future__ import annotations

import av
import numpy as np

from playful.gopro.gpmd_writer import add_gpmd_stream, mux_payloads
from playful.gopro.telemetry import SensorSeries


def write_mp4(path, payloads, *, seconds: float, fps: int = 30, gpmd: bool = True) -> None:
    """A small H.264 MP4; gpmd payloads are muxed as the video reaches their start time."""
    rng = np.random.default_rng(0)
    with av.open(str(path), "w") as out:
        video = out.add_stream("libx264", rate=fps)
        video.width, video.height, video.pix_fmt = 64, 48, "yuv420p"
        stream = add_gpmd_stream(out) if gpmd else None
        pending = list(payloads)
        for i in range(round(seconds * fps)):
            while pending and pending[0].start <= i / fps:
                mux_payloads(out, stream, [pending.pop(0)])
            frame = av.VideoFrame.from_ndarray(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8),
                                               format="rgb24")
            frame.pts = i
            out.mux(video.encode(frame))
        mux_payloads(out, stream, pending)
        out.mux(video.encode(None))


def imu_series(seconds: float = 2.0) -> list[SensorSeries]:
    """ACCL/GYRO at 200 Hz, CORI/GRAV once per 30 fps frame, smooth made-up motion."""
    t = np.arange(round(seconds * 200)) / 200
    f = np.arange(round(seconds * 30)) / 30
    accl = np.stack([np.sin(t), 9.81 + 0.3 * np.cos(3 * t), 0.5 * t - 1], 1)
    gyro = np.stack([0.3 * np.sin(2 * t), np.full_like(t, -0.2), 2.0 * np.cos(t)], 1)
    cori = np.stack([np.cos(0.2 * f), np.sin(0.2 * f), 0 * f, 0 * f], 1)
    grav = np.stack([0 * f, np.cos(0.2 * f), np.sin(0.2 * f)], 1)
    return [SensorSeries("ACCL", "Accelerometer", "m/s²", t, accl),
            SensorSeries("GYRO", "Gyroscope", "rad/s", t, gyro),
            SensorSeries("CORI", "CameraOrientation", "", f, cori),
            SensorSeries("GRAV", "Gravity Vector", "", f, grav)]


def play_video(out, *, seconds: float, seed: int, env: str, **options):
    """One synthetic play recording (320x240 at 10 fps, exact ground truth beside it); its path."""
    from playful.synth import SynthConfig, synth

    synth(SynthConfig(out=out, kind="play", recordings=1, seconds=seconds, fps=10, size=(320, 240), workers=1,
                      seed=seed, env=(env,), **options))
    return out / env / "GX010001.MP4"
