"""Feeding the VO while a recording decodes (``--poses vo``): grey frames at the tracking size, on threads.

The decoder hands every offered frame (``decode.kept_frames``'s ``tracker`` hook)
to :class:`VOFeeder`, which queues it. A tracking thread converts the frames the
tracker wants to grey and tracks them (the odometry's ``observe``); a second
thread runs the state machine on what it tracked (``add_observation``), in order,
so the result is the same as running the odometry inline. OpenCV and the decoder
release the GIL for their heavy work, so tracking overlaps decoding, JPEG encoding
and the state machine where a core is free: one recording's VO is paced by the
slower of its two halves, not by their sum. The queues are short: a VO slower than
the decoder holds the decoder back instead of piling frames up. Both the decoder
and the tracking thread only read a decoded frame's planes. A frame that needs
swscale (10-bit and other formats without an 8-bit Y plane) is converted before it
is queued: PyAV may keep one swscale context per frame, which the two threads would
then share.
"""

from __future__ import annotations

import logging
import queue
import threading

import cv2
import numpy as np

from playful.ingest.calibration import camera_for
from playful.ingest.config import IngestConfig
from playful.ingest.decode import VideoInfo, output_size, quarter_turns
from playful.ingest.discover import Recording
from playful.ingest.poses import FramePoses
from playful.ingest.vo.frames import Observation
from playful.ingest.imu_rotation import image_orientation, imu_rotation_source
from playful.ingest.vo.lens import lens_warning
from playful.ingest.vo.odometry import make_odometry
from playful.ingest.vo.options import VOOptions

log = logging.getLogger("playful.ingest")

__all__ = ["VOFeeder"]

QUEUE_FRAMES = 4        # decoded frames waiting for the tracking thread
QUEUE_OBSERVATIONS = 4  # tracked frames waiting for the state machine's
# default tracking rates (--vo-fps). Without IMU every offered frame is tracked, and 10 a second on 30 fps
# video gives fewer bad steps than 15, and a faster ingest (benchmarks/vo_noise.py --video-fps 30). With
# IMU, frames between kept ones are tracked only where following points is hard, up to 15 a second
VO_FPS_IMU, VO_FPS_NO_IMU = 15.0, 10.0


class VOFeeder:
    """Visual odometry fed with grayscale frames while the recording decodes (``--poses vo``).

    Tracks at ``config.vo_fps`` (default ``VO_FPS_IMU`` or ``VO_FPS_NO_IMU``; every decoded
    frame when the source is slower) plus every kept frame, at ``config.vo_size`` on the
    short side, in display orientation (the calibration describes the displayed image).
    IMU rotations are used unless ``vo_imu`` is off or the video is turned by a quarter
    turn (its camera axes then differ from the IMU's; a half turn is applied as such).
    Tracking and the odometry's state machine run on threads of their own (``threaded``;
    see the module docstring); :meth:`poses` or :meth:`close` ends them.
    """

    def __init__(self, vo, size: tuple[int, int], track_fps: float | None, label: str, threaded: bool = True,
                 name: str = "recording"):
        self.vo, self.size, self.track_fps, self.label, self.name = vo, size, track_fps, label, name
        self._error: BaseException | None = None
        self._frames: queue.Queue | None = None
        self._observations: queue.Queue | None = None
        self._threads: list[threading.Thread] = []
        if threaded:
            self._frames, self._observations = queue.Queue(QUEUE_FRAMES), queue.Queue(QUEUE_OBSERVATIONS)
            self._threads = [threading.Thread(target=self._track, name="playful-vo-track", daemon=True),
                             threading.Thread(target=self._pose, name="playful-vo", daemon=True)]
            for thread in self._threads:
                thread.start()

    @classmethod
    def create(cls, rec: Recording, info: VideoInfo, config: IngestConfig, joined) -> "VOFeeder":
        w, h = output_size(info.width, info.height, config.vo_size)
        camera = camera_for(rec.paths, info.width, info.height, config.calib, gopro=info.has_gpmd).scaled(w, h)
        rot = None
        if config.vo_imu and joined is not None:
            image = image_orientation(rec.paths, info.chapter_offsets, joined)  # stabilised video: CORI ⊗ IORI
            if image is not None:
                log.info("%s: VO takes the image orientation CORI x IORI (stabilised video)", rec.paths[0])
            rot = imu_rotation_source(joined, image)
        turns = (info.rotation // 90) % 4
        if rot is not None and turns % 2:
            log.warning("%s: video turned by %d degrees; VO ignores the IMU", rec.paths[0], info.rotation)
            rot = None
        elif rot is not None and turns == 2:
            flip, base = np.diag([-1.0, -1.0, 1.0]), rot
            rot = lambda t: None if (R := base(t)) is None else flip @ R @ flip  # noqa: E731
        vo = make_odometry(camera, VOOptions(mask=config.mask, track_size=config.vo_size), rot)
        fps = config.vo_fps or (VO_FPS_IMU if rot is not None else VO_FPS_NO_IMU)
        track_fps = fps if fps < info.fps * 0.999 else None
        return cls(vo, (w, h), track_fps, "vo+imu" if rot is not None else "vo", name=str(rec.paths[0]))

    def __call__(self, frame, time: float, kept: bool = True) -> None:
        if self._frames is None:
            observation = self._observe(frame, time, kept)
            if observation is not None:
                self.vo.add_observation(observation)
            return
        if self._error is not None:
            raise self._error
        if frame.format.name not in _LUMA_8BIT:
            frame = self._grey(frame)
        self._frames.put((frame, time, kept))

    def _track(self) -> None:
        """The tracking thread: frames in, observations out; None ends both queues."""
        while (item := self._frames.get()) is not None:
            if self._error is None:  # after an error, only drain: the decoder must never block
                try:
                    observation = self._observe(*item)
                    if observation is not None:
                        self._observations.put(observation)
                except BaseException as err:  # noqa: BLE001 - re-raised in the decoding thread
                    self._fail(err)
        self._observations.put(None)

    def _pose(self) -> None:
        """The state machine's thread."""
        while (observation := self._observations.get()) is not None:
            if self._error is None:
                try:
                    self.vo.add_observation(observation)
                except BaseException as err:  # noqa: BLE001 - re-raised in the decoding thread
                    self._fail(err)

    def _fail(self, err: BaseException) -> None:
        if self._error is None:  # the first error is the recording's
            self._error = err

    def close(self) -> None:
        """Stop the threads (these once they have taken every queued frame, and the VO's; idempotent)."""
        self._join()
        self.vo.close()

    def _join(self) -> None:
        if self._threads:
            self._frames.put(None)
            for thread in self._threads:
                thread.join()
            self._threads = []

    def _observe(self, frame, time: float, kept: bool) -> Observation | None:
        """The frame tracked, or None where the tracker does not want it."""
        if not self.vo.tracker.wants(kept):
            return None
        gray = frame if isinstance(frame, np.ndarray) else self._grey(frame)
        return self.vo.observe(gray, time, kept)

    def _grey(self, frame) -> np.ndarray:
        """A decoded frame as 8-bit grey at the tracking size, turned upright."""
        w, h = self.size
        k = quarter_turns(frame.rotation)
        size = (h, w) if k % 2 else (w, h)
        luma = _luma(frame)
        if luma is None:  # 10-bit and other formats: one swscale pass to 8-bit gray
            gray = frame.reformat(*size, format="gray", interpolation="AREA").to_ndarray()
        else:
            gray = luma if luma.shape[::-1] == size else cv2.resize(luma, size, interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(np.rot90(gray, k)) if k else gray

    def poses(self, times: np.ndarray) -> FramePoses:
        self._join()
        if self._error is not None:
            raise self._error
        track = self.vo.finish()
        T, valid, quality, segment = track.at(times)
        if track.lens is not None:
            log.info("%s: lens check: %s", self.name, track.lens.describe(self.vo.cam.model))
        warning = lens_warning(track.lens, self.vo.cam, self.name)
        if warning is not None:
            quality = quality * track.lens.quality_factor
        return FramePoses(T, valid, self.label, quality, segment, warning)


_LUMA_8BIT = {"yuv420p", "yuvj420p", "yuv422p", "yuvj422p", "yuv444p", "yuvj444p", "nv12", "nv21", "gray"}


def _luma(frame) -> np.ndarray | None:
    """The 8-bit Y plane of a decoded frame as a (h, w) view (no conversion), or None for other formats."""
    if frame.format.name not in _LUMA_8BIT:
        return None
    plane = frame.planes[0]
    rows = np.frombuffer(plane, np.uint8).reshape(plane.height, plane.line_size)
    return np.ascontiguousarray(rows[:, :plane.width])
