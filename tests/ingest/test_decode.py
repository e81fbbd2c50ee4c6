"""Decoder stage: probe, the frame selection rule, rotation, pixel formats, skipping, bad input."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from playful.ingest.decode import (
    DecodeError,
    DecodeStats,
    kept_frames,
    output_size,
    probe,
    quarter_turns,
)
from playful.ingest.frames_select import (
    TOLERANCE,
    SkipPlanner,
    may_be_kept,
    select_indices,
)
from playful.synth import SynthConfig, synth

RED = (255, 0, 0)


def picture(i: int, w: int, h: int) -> np.ndarray:
    """(h, w, 3) RGB: a red top-left quadrant on a smooth moving gradient (x264 uses B-frames on it)."""
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.stack([(xx * 2 + i * 5) % 200, (yy * 3 + i * 2) % 200 + 40, (xx + yy + i * 7) % 200 + 40], -1)
    img = img.astype(np.uint8)
    img[: h // 2, : w // 2] = RED
    return img


def write_video(path: Path, n: int = 20, w: int = 64, h: int = 48, *, codec: str = "libx264",
                pix_fmt: str = "yuv420p", rate: int = 10, pts: list[int] | None = None,
                time_base: Fraction | None = None, rotation: int | None = None,
                options: dict | None = None, movflags: str | None = None) -> Path:
    container_options = {"movflags": movflags} if movflags else {}
    with av.open(str(path), "w", format="mp4", options=container_options) as out:
        s = out.add_stream(codec, rate=rate)
        s.width, s.height, s.pix_fmt = w, h, pix_fmt
        s.options = {"x265-params": "log-level=error"} if codec == "libx265" else {}
        s.options = s.options | (options or {})
        if time_base is not None:
            s.codec_context.time_base = s.time_base = time_base
        if rotation is not None:
            s.set_display_rotation(rotation)  # counter-clockwise, as VideoFrame.rotation reads it
        for i in range(n):
            frame = av.VideoFrame.from_ndarray(picture(i, w, h), format="rgb24")
            frame.pts = i if pts is None else pts[i]
            if time_base is not None:
                frame.time_base = time_base
            out.mux(s.encode(frame))
        out.mux(s.encode(None))
    return path


def rgb(jpeg: bytes) -> np.ndarray:
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def is_red(patch: np.ndarray) -> bool:
    r, g, b = patch.reshape(-1, 3).mean(0)
    return r > 200 and g < 60 and b < 60


@pytest.fixture(scope="module")
def chapters(tmp_path_factory) -> list[Path]:
    out = tmp_path_factory.mktemp("synth")
    synth(SynthConfig(out=out, recordings=1, seconds=2, fps=10, env=("kitchen",), chapter_seconds=1.0))
    return sorted((out / "kitchen").glob("GX*.MP4"))


@pytest.fixture(scope="module")
def bframes(tmp_path_factory) -> Path:
    """2 s at 30 fps, H.264 with non-reference B-frames (b-pyramid off: every B is droppable)."""
    path = tmp_path_factory.mktemp("b") / "b.mp4"
    return write_video(path, 60, 96, 64, rate=30,
                       options={"x264-params": "bframes=3:b-adapt=0:b-pyramid=none:keyint=30"})


# ---- the selection rule -------------------------------------------------------------


def test_rule_regular_rate_keeps_every_kth_frame():
    times = [i / 30 for i in range(90)]
    assert select_indices(times, 30, 3.0) == list(range(90))
    assert select_indices(times, 10, 3.0) == list(range(0, 90, 3))
    # 29.97 source at 5 fps: s_1 = 0.2 is first reached by frame 6 (0.2002)
    assert select_indices([i * 1001 / 30000 for i in range(30)], 5, 1.0) == [0, 6, 12, 18, 24]


def test_rule_tolerance_and_duration():
    # a frame a hair before its sample time (float rounding) is still the one kept
    assert select_indices([0.0, 0.2 - TOLERANCE / 10, 0.4], 5, 0.6) == [0, 1, 2]
    assert select_indices([0.0, 0.2 - 10 * TOLERANCE, 0.4], 5, 0.6) == [0, 2]
    # sample times stop before the duration: s = 0.4 is not < 0.4
    assert select_indices([0.0, 0.2, 0.4], 5, 0.4) == [0, 1]


def test_rule_gaps_and_fast_targets_keep_each_frame_once():
    # variable frame rate: the frame at 0.9 covers samples 0.4..0.8, kept once
    assert select_indices([0.0, 0.04, 0.3, 0.9, 0.94, 1.5], 5, 1.6) == [0, 2, 3, 5]
    # target above the source rate: every frame once, no repeats
    assert select_indices([i / 10 for i in range(10)], 25, 1.0) == list(range(10))


def test_predecessor_form_matches_the_rule():
    rng = np.random.default_rng(3)
    for _ in range(200):
        times = np.cumsum(rng.exponential(0.07, 40))
        fps = float(rng.choice([1, 5, 7.5, 29.97, 60]))
        kept = select_indices(times, fps, times[-1])
        prev = [None] + list(times[:-1])
        assert kept == [i for i, t in enumerate(times) if may_be_kept(prev[i], t, fps, times[-1])]


def test_skip_planner_never_drops_a_kept_frame():
    times = [i / 30 for i in range(300)]
    kept = set(select_indices(times, 5, 10.0))
    # decode order of I BBB P ...: each P comes before the three B-frames shown before it
    order = [0] + [j for g in range(1, 300, 4) for j in (g + 3, g, g + 1, g + 2) if j < 300]
    for history, lookahead in ((64, 6), (4, 6), (64, 0)):  # short memory or no lookahead: safe, less skipping
        planner, needed = SkipPlanner(5, 10.0, history=history), set()
        for k, i in enumerate(order):
            planner.see(times[i])
            if k >= lookahead:
                j = order[k - lookahead]
                needed |= {j} if planner.needed(times[j]) else set()
        needed |= {j for j in order[len(order) - lookahead:] if planner.needed(times[j])}
        assert kept <= needed
        if (history, lookahead) == (64, 6):
            assert needed == kept  # with enough lookahead the plan is exact


# ---- probe and chapters -------------------------------------------------------------


def test_probe_synth_chapters(chapters):
    assert [p.name for p in chapters] == ["GX010001.MP4", "GX020001.MP4"]
    info = probe(chapters)
    assert info.paths == tuple(str(p) for p in chapters)
    assert info.chapter_offsets == (0.0, 1.0)
    assert info.duration == pytest.approx(2.0)
    assert (info.width, info.height, info.fps, info.codec) == (320, 240, 10.0, "h264")
    assert (info.bit_depth, info.pix_fmt, info.rotation) == (8, "yuv420p", 0)
    assert (info.interlaced, info.has_gpmd) == (False, True)


def test_chapter_offset_is_last_pts_plus_duration(chapters):
    with av.open(str(chapters[0])) as c:
        last = list(c.decode(video=0))[-1]
        assert float((last.pts + last.duration) * last.time_base) == probe(chapters).chapter_offsets[1]


def test_chapters_join_on_one_timeline(chapters):
    stats = DecodeStats()
    frames = list(kept_frames(chapters, fps=5, size=120, stats=stats))
    assert [f.index for f in frames] == list(range(10))
    assert [f.source_index for f in frames] == list(range(0, 20, 2))
    assert [f.chapter for f in frames] == [0] * 5 + [1] * 5
    assert [f.time for f in frames] == pytest.approx([j / 5 for j in range(10)])
    assert [f.pts for f in frames[5:7]] == [0, 2048]  # chapter 2's own clock restarts at 0 (1/10240)
    assert (frames[0].width, frames[0].height) == (160, 120)
    assert (stats.decoded + stats.skipped, stats.kept, stats.lost, stats.errors) == (20, 10, 0, [])


@pytest.mark.slow
def test_gopro_files(gopro_dir):
    karma, heromode = gopro_dir / "karma.mp4", gopro_dir / "max-heromode.mp4"
    info = probe([heromode])
    assert (info.width, info.height, info.codec, info.pix_fmt, info.has_gpmd) == (848, 480, "h264", "yuvj420p", True)
    assert info.fps == pytest.approx(29.97, abs=1e-3) and info.duration == pytest.approx(315 * 1001 / 30000)
    for path, total, kept, size in ((heromode, 315, 53, (452, 256)), (karma, 362, 61, (455, 256))):
        stats = DecodeStats()
        frames = list(kept_frames([path], fps=5, size=256, stats=stats))
        assert (stats.decoded + stats.skipped, stats.lost, len(frames), stats.kept) == (total, 0, kept, kept)
        assert [f.source_index for f in frames[:4]] == [0, 6, 12, 18]
        assert frames[1].time == pytest.approx(6 * 1001 / 30000)
        assert {(f.width, f.height) for f in frames} == {size}


# ---- pixels: RGB order, rotation, 10-bit, odd sizes, interlacing -----------------


@pytest.mark.parametrize("rotation, corner", [(0, "tl"), (90, "bl"), (180, "br"), (270, "tr")])
def test_rotation_from_display_matrix(tmp_path, rotation, corner):
    path = write_video(tmp_path / "r.mp4", 3, 64, 48, rotation=rotation)
    info = probe([path])
    assert info.rotation == rotation
    assert (info.width, info.height) == ((48, 64) if rotation in (90, 270) else (64, 48))
    f = next(kept_frames([path], fps=10, size=256))
    img = rgb(f.jpeg)
    assert img.shape == (info.height, info.width, 3) == (f.height, f.width, 3)
    h, w = img.shape[:2]
    quads = {"tl": img[: h // 2, : w // 2], "tr": img[: h // 2, w // 2:],
             "bl": img[h // 2:, : w // 2], "br": img[h // 2:, w // 2:]}
    core = {k: q[4:-4, 4:-4] for k, q in quads.items()}  # away from JPEG/chroma edge blur
    assert [k for k, q in core.items() if is_red(q)] == [corner]


def test_quarter_turns():
    assert [quarter_turns(r) for r in (0, 90, -90, 180, -180, 270, 89.6, float("nan"))] == [0, 1, 3, 2, 2, 3, 1, 0]


def test_hevc_10bit(tmp_path):
    path = write_video(tmp_path / "h10.mp4", 10, 64, 48, codec="libx265", pix_fmt="yuv420p10le")
    info = probe([path])
    assert (info.codec, info.bit_depth, info.pix_fmt) == ("hevc", 10, "yuv420p10le")
    frames = list(kept_frames([path], fps=5, size=256))
    assert [f.source_index for f in frames] == [0, 2, 4, 6, 8]
    img = rgb(frames[0].jpeg)
    assert is_red(img[4:20, 4:28]) and not is_red(img[28:44, 36:60])
    # 8-bit output keeps the gradient: the top row of the right half matches the source within JPEG error
    want = picture(0, 64, 48)[30:40, 40:60].astype(int)
    assert np.abs(img[30:40, 40:60].astype(int) - want).mean() < 12


def test_odd_size_scales_and_never_upscales(tmp_path):
    path = write_video(tmp_path / "odd.mp4", 4, 321, 241, pix_fmt="yuv444p")
    assert (probe([path]).width, probe([path]).height) == (321, 241)
    small = next(kept_frames([path], fps=10, size=120))
    assert (small.width, small.height) == (160, 120) and rgb(small.jpeg).shape == (120, 160, 3)
    full = next(kept_frames([path], fps=10, size=256))
    assert (full.width, full.height) == (321, 241)
    assert is_red(rgb(full.jpeg)[10:110, 10:150])


def test_output_size():
    assert output_size(1920, 1080, 256) == (455, 256)
    assert output_size(1080, 1920, 256) == (256, 455)
    assert output_size(854, 480, 256) == (455, 256)
    assert output_size(320, 240, 256) == (320, 240)


def test_interlaced_flag(tmp_path):
    path = write_video(tmp_path / "i.mp4", 4, 64, 48, options={"flags": "+ilme+ildct", "x264-params": "interlaced=1"})
    assert probe([path]).interlaced
    assert not probe([write_video(tmp_path / "p.mp4", 4, 64, 48)]).interlaced
    assert len(list(kept_frames([path], fps=10, size=256))) == 4  # kept as coded; no deinterlacing


# ---- timing: variable frame rate, fast targets --------------------------------------


def test_variable_frame_rate(tmp_path):
    ms = [0, 40, 80, 300, 340, 900, 940, 980, 1500, 1540]
    path = write_video(tmp_path / "vfr.mp4", len(ms), pts=ms, time_base=Fraction(1, 1000), options={"bf": "0"})
    info = probe([path])
    assert info.duration == pytest.approx(1.54 + 0.1)  # last pts + its duration (1 / the nominal 10 fps)
    frames = list(kept_frames([path], fps=5, size=256))
    # samples 0, .2, .4, ... 1.4: 0.3 covers .2; 0.9 covers .4-.8; 1.5 covers 1.0-1.4
    assert [f.source_index for f in frames] == [0, 3, 5, 8]
    assert [f.time for f in frames] == pytest.approx([0.0, 0.3, 0.9, 1.5])
    every = list(kept_frames([path], fps=100, size=256))
    assert [f.time for f in every] == pytest.approx([t / 1000 for t in ms])


# ---- skipping non-reference frames --------------------------------------------------


def test_skip_nonref_is_identical_to_full_decode(bframes):
    full_stats, skip_stats = DecodeStats(), DecodeStats()
    full = list(kept_frames([bframes], fps=5, size=48, stats=full_stats, skip_nonref=False))
    skip = list(kept_frames([bframes], fps=5, size=48, stats=skip_stats, skip_nonref=True))
    assert [f.source_index for f in full] == list(range(0, 60, 6))
    assert skip == full  # same indices, times, pts and JPEG bytes
    assert (full_stats.decoded, full_stats.skipped) == (60, 0)
    assert skip_stats.skipped >= 30 and skip_stats.decoded + skip_stats.skipped == 60
    assert skip_stats.lost == full_stats.lost == 0


def test_skip_nonref_with_every_frame_kept(bframes):
    stats = DecodeStats()
    assert [f.source_index for f in kept_frames([bframes], fps=30, size=48, stats=stats)] == list(range(60))
    assert stats.skipped == 0


def test_tracker_sees_kept_frames_and_frames_at_its_rate(bframes):
    seen = []
    kept = list(kept_frames([bframes], fps=5, size=48, skip_nonref=True, tracker=lambda f, t, k: seen.append((t, k)),
                            track_fps=15))
    times = [t for t, _ in seen]
    assert [round(t * 30) for t in times] == list(range(0, 60, 2))  # 15 of the 30 frames per second
    assert [t for t, k in seen if k] == [f.time for f in kept]  # kept frames flagged, in order, before yield
    assert len(kept) == 10
    every = []
    list(kept_frames([bframes], fps=5, size=48, tracker=lambda f, t, k: every.append(k)))
    assert len(every) == 60 and sum(every) == 10


# ---- bad input ----------------------------------------------------------------------


def test_unreadable_files_name_the_file(tmp_path):
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    noise = tmp_path / "noise.mp4"
    noise.write_bytes(np.random.default_rng(0).integers(0, 256, 20000, dtype=np.uint8).tobytes())
    whole = write_video(tmp_path / "whole.mp4", 20).read_bytes()  # moov at the end
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(whole[: len(whole) // 2])
    for path, words in ((tmp_path / "missing.mp4", "no such file"), (empty, "empty file"),
                        (noise, "not a readable video file"), (cut, "not a readable video file")):
        with pytest.raises(DecodeError, match=words) as e:
            kept_frames([path], fps=5, size=64)
        assert str(path) in str(e.value)


def test_no_video_stream(tmp_path):
    audio = tmp_path / "audio.mp4"
    with av.open(str(audio), "w") as out:
        s = out.add_stream("aac", rate=48000, layout="mono")
        for i in range(5):
            frame = av.AudioFrame.from_ndarray(np.zeros((1, 1024), np.float32), format="fltp", layout="mono")
            frame.sample_rate, frame.pts = 48000, i * 1024
            out.mux(s.encode(frame))
        out.mux(s.encode(None))
    data = tmp_path / "data.mp4"
    with av.open(str(data), "w") as out:
        s = out.add_data_stream("bin_data")
        packet = av.Packet(b"DEVC" + bytes(12))
        packet.stream, packet.time_base, packet.pts, packet.dts = s, Fraction(1, 1000), 0, 0
        out.mux(packet)
    for path, kind in ((audio, "audio"), (data, "data")):
        with pytest.raises(DecodeError, match=f"no video stream \\(streams: {kind}\\)") as e:
            probe([path])
        assert str(path) in str(e.value)


@pytest.mark.parametrize("movflags", ["faststart", "frag_keyframe+empty_moov+default_base_moof"])
def test_truncated_stream_keeps_the_good_frames(tmp_path, movflags):
    whole = write_video(tmp_path / "whole.mp4", 30, 96, 64, movflags=movflags, options={"g": "10"}).read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(whole[: len(whole) // 2])
    stats = DecodeStats()
    frames = list(kept_frames([cut], fps=10, size=64, stats=stats))
    assert 5 <= len(frames) < 20 and [f.source_index for f in frames] == list(range(len(frames)))
    # the rest is lost: the header promised 30 frames (faststart sample table) or 2 s at 10 fps
    # (the fragments' durations that survived the cut)
    assert stats.lost >= 1 and stats.decoded + stats.lost == (30 if movflags == "faststart" else 20)
    assert stats.errors and all(str(cut) in m for m in stats.errors)
    assert is_red(rgb(frames[-1].jpeg)[4:28, 4:44])


@pytest.mark.parametrize("skip_nonref", [False, True])
def test_corruption_mid_stream(tmp_path, skip_nonref):
    data = bytearray(write_video(tmp_path / "ok.mp4", 30, 96, 64, movflags="faststart",
                                 options={"g": "5", "bf": "0"}).read_bytes())
    mid = len(data) // 2
    data[mid: mid + 1500] = np.random.default_rng(1).integers(0, 256, 1500, dtype=np.uint8).tobytes()
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(bytes(data))
    stats = DecodeStats()
    frames = list(kept_frames([bad], fps=10, size=64, stats=stats, skip_nonref=skip_nonref))
    assert stats.decoded + stats.lost == 30 and stats.lost >= 1
    assert len(frames) == stats.decoded >= 20 and frames[-1].time == pytest.approx(2.9)
    # frames after the damage keep their place: a failed packet still takes its number
    assert [f.source_index for f in frames] == [round(f.time * 10) for f in frames]
    assert [f.time for f in frames] == pytest.approx(sorted(f.time for f in frames))
    assert stats.errors and all(str(bad) in m for m in stats.errors)


def test_bad_options(chapters):
    for kwargs, words in (({"fps": 0, "size": 64}, "fps"), ({"fps": 5, "size": 0}, "size"),
                          ({"fps": 5, "size": 64, "jpeg_quality": 101}, "jpeg_quality")):
        with pytest.raises(ValueError, match=words):
            kept_frames(chapters, **kwargs)
