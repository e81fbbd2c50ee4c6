"""Decoding GoPro videos with PyAV: probe a recording, stream the frames that ingest keeps.

A recording is one or more chapters (GX01NNNN.MP4, GX02NNNN.MP4, ...), each with
timestamps from 0, joined onto one timeline: chapter k starts at the sum of the
durations of the chapters before it, a chapter's duration being its video
stream's duration from the container header (MP4: the track's sum of sample
durations, i.e. the last frame's pts + its duration - the first pts).

:func:`kept_frames` keeps frames by presentation time (rule in
``playful.ingest.frames_select``) and converts only those, in one swscale pass:
any bit depth (10-bit HEVC) and odd size to 8-bit BGR with the frame's own
matrix and range, short side scaled down to ``size`` (area filter, never up),
then turned by the display matrix rotation, then OpenCV JPEG. Interlaced
video is recorded as such (``VideoInfo.interlaced``) but not deinterlaced.
With ``skip_nonref`` the decoder drops non-reference frames that the rule
cannot keep; the output is identical to a full decode's.

    info = probe([Path("GX010001.MP4"), Path("GX020001.MP4")])
    for f in kept_frames(info.paths, fps=5, size=256, info=info): ...
"""

from __future__ import annotations

import bisect
import logging
import math
import numbers
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import av
import cv2
import numpy as np

from playful.ingest.frames_select import FrameSelector, SkipPlanner
from playful.gopro.telemetry import find_gpmd_stream

log = logging.getLogger(__name__)

__all__ = [
    "DecodeError",
    "DecodeStats",
    "KeptFrame",
    "VideoInfo",
    "frame_jpeg",
    "kept_frames",
    "output_size",
    "probe",
    "quarter_turns",
]

LOOKAHEAD = 16  # packets read ahead of the decoder; deeper than any B-frame reordering
MAX_ERRORS = 50  # messages kept per DecodeStats; a broken file can fail on every packet
INTERLACED_FIELD_ORDERS = {2, 3, 4, 5}  # AV_FIELD_TT, BB, TB, BT


class DecodeError(ValueError):
    """A video that cannot be decoded at all; the message names the file and the problem."""


@dataclass(frozen=True)
class VideoInfo:
    paths: tuple[str, ...]  # the chapters, in order
    duration: float  # seconds, whole recording (sum of chapters)
    fps: float  # average frame rate of the video stream
    width: int  # displayed size, after rotation
    height: int
    codec: str  # "h264", "hevc", ...
    bit_depth: int
    pix_fmt: str
    rotation: int  # counter-clockwise degrees the picture is turned for display (0, 90, 180, 270)
    interlaced: bool
    chapter_offsets: tuple[float, ...]  # start (s) of each chapter on the recording timeline
    has_gpmd: bool  # a "GoPro MET" / bin_data telemetry track


@dataclass(frozen=True)
class KeptFrame:
    index: int  # 0.. among kept frames
    source_index: int  # frame number in presentation order over the whole recording (all chapters)
    chapter: int  # 0-based
    time: float  # seconds from the recording start
    pts: int  # in the chapter stream's time base
    jpeg: bytes
    width: int
    height: int


@dataclass
class DecodeStats:
    decoded: int = 0  # frames that came out of the decoder intact
    kept: int = 0
    lost: int = 0  # packets that failed to decode, corrupt frames, frames missing from a truncated file
    skipped: int = 0  # non-reference frames not decoded (skip_nonref)
    errors: list[str] = field(default_factory=list)  # the first MAX_ERRORS messages, each naming the file

    def record(self, message: str) -> None:
        log.warning("%s", message)
        if len(self.errors) < MAX_ERRORS:
            self.errors.append(message)


# ---- probe ---------------------------------------------------------------------------


def _open(path: Path):
    """An open container with a video stream, or a DecodeError saying why not."""
    if not path.is_file():
        raise DecodeError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise DecodeError(f"{path}: empty file (0 bytes)")
    try:
        container = av.open(str(path))
    except (av.FFmpegError, UnicodeDecodeError) as e:
        raise DecodeError(f"{path}: not a readable video file ({e})") from e
    if not container.streams.video:
        kinds = ", ".join(s.type for s in container.streams) or "none"
        container.close()
        raise DecodeError(f"{path}: no video stream (streams: {kinds})")
    return container


def _stream_seconds(container, stream, path: Path) -> float:
    if stream.duration and stream.time_base:
        return float(stream.duration * stream.time_base)
    if container.duration:  # e.g. Matroska: only the container knows
        return container.duration / av.time_base
    raise DecodeError(f"{path}: the header gives no duration")


def _first_frame(container, stream, path: Path):
    try:
        for packet in container.demux(stream):
            for frame in packet.decode():
                return frame
    except av.FFmpegError as e:
        raise DecodeError(f"{path}: the first video frame does not decode ({e})") from e
    raise DecodeError(f"{path}: no decodable video frame")


def quarter_turns(rotation: float) -> int:
    """Display rotation (counter-clockwise degrees) as np.rot90's k in 0..3."""
    return 0 if not math.isfinite(rotation) else round(rotation / 90) % 4


def probe(paths: Sequence[Path]) -> VideoInfo:
    """Header facts of a recording; decodes only the first frame (rotation, interlacing)."""
    paths = [Path(p) for p in paths]
    if not paths:
        raise DecodeError("probe: no video files given")
    durations = []
    for k, path in enumerate(paths):
        with _open(path) as container:
            stream = container.streams.video[0]
            durations.append(_stream_seconds(container, stream, path))
            if k == 0:
                first = _describe(container, stream, path)
                has_gpmd = find_gpmd_stream(container) is not None
            else:
                _check_chapter(stream, first, path)
    offsets = tuple(float(sum(durations[:k])) for k in range(len(paths)))
    return VideoInfo(paths=tuple(str(p) for p in paths), duration=float(sum(durations)),
                     chapter_offsets=offsets, has_gpmd=has_gpmd, **first)


def _describe(container, stream, path: Path) -> dict:
    cc = stream.codec_context
    frame = _first_frame(container, stream, path)
    rotation = 90 * quarter_turns(frame.rotation)
    w, h = (frame.height, frame.width) if rotation in (90, 270) else (frame.width, frame.height)
    rate = stream.average_rate or stream.guessed_rate or 0
    return {"fps": float(rate), "width": w, "height": h, "codec": cc.name, "pix_fmt": frame.format.name,
            "bit_depth": frame.format.components[0].bits, "rotation": rotation,
            "interlaced": frame.interlaced_frame or cc.field_order in INTERLACED_FIELD_ORDERS}


def _check_chapter(stream, first: dict, path: Path) -> None:
    """Chapters of one recording share codec and size; anything else is not a chapter."""
    cc = stream.codec_context
    w, h = (cc.height, cc.width) if first["rotation"] in (90, 270) else (cc.width, cc.height)
    if cc.name != first["codec"] or (w, h) != (first["width"], first["height"]):
        raise DecodeError(f"{path}: {cc.name} {cc.width}x{cc.height} does not continue the first chapter "
                          f"({first['codec']} {first['width']}x{first['height']} displayed)")


# ---- converting one kept frame -----------------------------------------------------


def output_size(width: int, height: int, size: int) -> tuple[int, int]:
    """Scale so the short side is ``size``, aspect kept; never up (that adds bytes, not detail)."""
    short = min(width, height)
    if short <= size:
        return width, height
    scale = size / short
    return ((size, max(1, round(height * scale))) if width == short
            else (max(1, round(width * scale)), size))


def frame_jpeg(frame, size: int, quality: int = 90) -> tuple[bytes, int, int]:
    """(JPEG bytes, width, height) of a decoded frame as displayed: rotated, scaled, RGB content."""
    w, h = output_size(frame.width, frame.height, size)
    # One swscale pass scales (area filter) and converts to 8-bit BGR, honouring the
    # frame's matrix and range (BT.709, full-range yuvj, 10-bit); cheaper than a
    # full-size array through cv2.resize (benchmarks/ingest.py measures both).
    bgr = frame.reformat(w, h, format="bgr24", interpolation="AREA").to_ndarray()  # (h, w, 3) uint8
    k = quarter_turns(frame.rotation)
    if k:
        bgr = np.ascontiguousarray(np.rot90(bgr, k))  # rot90 turns counter-clockwise, like the matrix
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError(f"OpenCV failed to encode a {bgr.shape} JPEG")
    return buf.tobytes(), bgr.shape[1], bgr.shape[0]


# ---- decoding ------------------------------------------------------------------------


def kept_frames(paths: Sequence[Path], *, fps: float, size: int, jpeg_quality: int = 90,
                stats: DecodeStats | None = None, skip_nonref: bool = True,
                info: VideoInfo | None = None, threads: int = 0,
                tracker: Callable[[object, float, bool], None] | None = None,
                track_fps: float | None = None) -> Iterator[KeptFrame]:
    """The kept frames of a recording (its chapters in order), streamed.

    ``tracker(frame, time, kept)``, if given, also sees decoded frames (PyAV frames,
    not converted) at ``track_fps`` by the same selection rule (None: every decoded
    frame), and every kept frame (``kept`` True), in presentation order and before
    the kept frame is yielded; visual odometry may track at this higher rate. Frames
    it is offered are never skipped.

    ``threads`` caps the decoder's threads (0: FFmpeg picks, one per core); with
    several worker processes, cores / workers each avoids oversubscription.

    Probes first (unless given ``info = probe(paths)``), so a DecodeError for an
    unreadable file comes from this call; errors inside a stream are counted in
    ``stats`` and decoding goes on.
    """
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"fps must be a positive number of frames per second, got {fps}")
    if not (isinstance(size, numbers.Integral) and not isinstance(size, bool) and size >= 1):
        raise ValueError(f"size must be a positive whole number of pixels (the short side), got {size!r}")
    if not (1 <= jpeg_quality <= 100):
        raise ValueError(f"jpeg_quality must be in 1..100, got {jpeg_quality}")
    if info is None or list(info.paths) != [str(p) for p in paths]:
        info = probe(paths)
    if threads < 0:
        raise ValueError(f"threads must be 0 (automatic) or positive, got {threads}")
    if track_fps is not None and not (track_fps > 0 and math.isfinite(track_fps)):
        raise ValueError(f"track_fps must be a positive number of frames per second or None, got {track_fps}")
    return _kept(info, fps, size, jpeg_quality, stats if stats is not None else DecodeStats(), skip_nonref, threads,
                 tracker, track_fps)


def _kept(info: VideoInfo, fps: float, size: int, quality: int, stats: DecodeStats,
          skip_nonref: bool, threads: int, tracker=None, track_fps: float | None = None) -> Iterator[KeptFrame]:
    selector = FrameSelector(fps, info.duration)
    tracked = FrameSelector(track_fps, info.duration) if tracker is not None and track_fps else None
    planner = SkipPlanner(fps, info.duration) if skip_nonref else None
    if planner is not None and tracker is not None:
        planner = _EitherPlanner(planner, SkipPlanner(track_fps, info.duration)) if track_fps else None
    base = kept = 0  # base: frames of the chapters before, in presentation order
    for chapter, (path, offset) in enumerate(zip(info.paths, info.chapter_offsets)):
        reader = _ChapterReader(Path(path), offset, planner, stats, threads)
        for frame, time, slot in reader.frames():
            keep = selector.offer(time)
            if tracker is not None and ((tracked.offer(time) if tracked is not None else True) or keep):
                tracker(frame, time, keep)
            if not keep:
                continue
            jpeg, w, h = frame_jpeg(frame, size, quality)
            stats.kept += 1
            yield KeptFrame(kept, base + slot, chapter, time, int(frame.pts), jpeg, w, h)
            kept += 1
        base += reader.slots


class _EitherPlanner:
    """A frame is needed if either planner needs it (kept frames and tracked frames)."""

    def __init__(self, a: SkipPlanner, b: SkipPlanner):
        self.a, self.b = a, b

    def see(self, time: float) -> None:
        self.a.see(time)
        self.b.see(time)

    def needed(self, time: float) -> bool:
        return self.a.needed(time) or self.b.needed(time)


class _Slots:
    """Numbers a chapter's frames in presentation order: a frame's slot is the count of
    packets sent to the decoder with a smaller pts.

    Packets dropped by NONREF or lost to decode errors keep their place, so slots
    agree between full and skipping decodes and survive damage (a frame-threaded
    decoder reports an error some packets late, so errors cannot name the frame).
    """

    def __init__(self):
        self.emerged = self._passed = 0
        self._waiting: list[int] = []  # sorted pts of sent packets not yet passed by a decoded frame
        self._nonref: set[int] = set()  # pts sent with skip_frame NONREF, not seen decoded
        self.skipped = 0

    def sent(self, pts: int | None, nonref: bool) -> None:
        if pts is not None:
            bisect.insort(self._waiting, pts)
            if nonref:
                self._nonref.add(pts)

    def number(self, pts: int | None) -> int:
        self.emerged += 1
        if pts is None:
            return self._passed
        i = bisect.bisect_left(self._waiting, pts)
        self._passed += i
        del self._waiting[:i]
        slot = self._passed
        if self._waiting and self._waiting[0] == pts:
            del self._waiting[0]
            self._passed += 1
        self._nonref.discard(pts)  # sent with NONREF but decoded: a reference frame
        return slot

    def close(self) -> int:
        """The chapter's frame count, once every packet has been decoded."""
        self.skipped = len(self._nonref)
        return self._passed + len(self._waiting)


class _ChapterReader:
    """One chapter: packets in decode order -> intact frames with recording times.

    ``frames()`` yields (frame, time, slot), slot numbering the chapter's frames
    in presentation order (see _Slots); afterwards ``slots`` is their count.
    """

    def __init__(self, path: Path, offset: float, planner: SkipPlanner | None, stats: DecodeStats,
                 threads: int = 0):
        self.path, self.offset, self.planner, self.stats = path, offset, planner, stats
        self.threads = threads
        self.slots = self.sent = self.failed = 0
        self._numbers = _Slots()
        self._start, self._tb = 0, (0, 1)

    def _time(self, pts: int) -> float:
        return self.offset + (pts - self._start) * self._tb[0] / self._tb[1]

    def frames(self) -> Iterator[tuple[object, float, int]]:
        with _open(self.path) as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"  # frame + slice threads
            if self.threads:
                stream.codec_context.thread_count = self.threads
            # time = chapter offset + (pts - the chapter's first pts) * time base
            self._start = stream.start_time or 0
            self._tb = (stream.time_base.numerator, stream.time_base.denominator)
            cc = stream.codec_context
            for packet, needed in self._planned(self._packets(container, stream)):
                cc.skip_frame = "DEFAULT" if needed else "NONREF"  # read per packet, also by frame threads
                self._numbers.sent(packet.pts, nonref=not needed)
                yield from self._decode(cc, packet)
            cc.skip_frame = "DEFAULT"
            yield from self._decode(cc, None)
            self._account(stream)

    def _packets(self, container, stream) -> Iterator:
        """Video packets with data; a demux error ends the chapter, recorded, not raised."""
        demux = container.demux(stream)
        while True:
            try:
                packet = next(demux)
            except StopIteration:
                return
            except av.FFmpegError as e:
                self.stats.record(f"{self.path}: reading stopped after {self.sent} packets: {e}")
                return
            if packet.size:
                self.sent += 1
                yield packet

    def _planned(self, packets) -> Iterator[tuple[object, bool]]:
        """(packet, needed): without a planner every packet is needed."""
        if self.planner is None:
            yield from ((p, True) for p in packets)
            return
        ahead: deque = deque()
        for packet in packets:
            if packet.pts is not None:
                self.planner.see(self._time(packet.pts))
            ahead.append(packet)
            if len(ahead) > LOOKAHEAD:
                yield self._plan(ahead.popleft())
        while ahead:
            yield self._plan(ahead.popleft())

    def _plan(self, packet) -> tuple[object, bool]:
        return packet, packet.pts is None or self.planner.needed(self._time(packet.pts))

    def _decode(self, cc, packet) -> Iterator[tuple[object, float, int]]:
        try:
            frames = cc.decode(packet)
        except av.FFmpegError as e:
            self.failed += 1
            where = "at the end of the stream" if packet is None else f"at pts {packet.pts}"
            self.stats.record(f"{self.path}: a packet {where} failed to decode: {e}")
            return
        for frame in frames:
            slot = self._numbers.number(frame.pts)
            if frame.pts is None or frame.is_corrupt:
                self.stats.lost += 1
                self.stats.record(f"{self.path}: frame {slot} is corrupt or has no timestamp; dropped")
                continue
            self.stats.decoded += 1
            yield frame, self._time(frame.pts), slot

    def _account(self, stream) -> None:
        """Skipped and lost frames of the chapter, once its packets are all decoded."""
        self.slots = self._numbers.close()
        skipped = self._numbers.skipped
        self.stats.skipped += skipped
        silent = max(0, self.sent - self.failed - self._numbers.emerged - skipped)
        expected = stream.frames or round(_stream_seconds_or_zero(stream) * float(stream.average_rate or 0))
        missing = max(0, expected - self.sent)
        if missing:
            self.stats.record(f"{self.path}: {missing} of {expected} frames missing (file truncated?)")
        self.stats.lost += self.failed + silent + missing


def _stream_seconds_or_zero(stream) -> float:
    return float(stream.duration * stream.time_base) if stream.duration and stream.time_base else 0.0
