"""The VO feeder (playful.ingest.vo_feeder): its thread gives the inline result, passes errors on, never lingers."""

from __future__ import annotations

import threading

import av
import numpy as np
import pyarrow.parquet as pq
import pytest
from threadpoolctl import threadpool_info

from playful.ingest import IngestConfig, ingest
from playful.ingest import catalog as cat
from playful.ingest.vo_feeder import QUEUE_OBSERVATIONS, VOFeeder
from tests.ingest.helpers import play_video


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    return play_video(tmp_path_factory.mktemp("feeder"), seconds=4, seed=5, env="garage")


def vo_threads() -> list[threading.Thread]:
    """The feeder's threads (``playful-vo-track``, ``playful-vo``) and the refinement's (``playful-ba_0``)."""
    return [t for t in threading.enumerate() if t.name.startswith(("playful-vo", "playful-ba"))]


def ingest_poses(video, out, monkeypatch, threaded: bool, imu: bool) -> dict:
    init = VOFeeder.__init__
    monkeypatch.setattr(VOFeeder, "__init__", lambda self, *a, **k: init(self, *a, **(k | {"threaded": threaded})))
    summary = ingest(IngestConfig(videos=video, out=out, fps=5, size=64, poses="vo", workers=1, vo_imu=imu))
    (row,) = summary.rows
    assert row.status == "ok", row.error
    return pq.read_table(cat.frames_path(out, row.id), columns=["pose", "pose_valid", "pose_quality"]).to_pydict()


@pytest.mark.parametrize("imu", [True, False])
def test_threaded_feeding_gives_exactly_the_inline_poses(video, tmp_path, monkeypatch, imu):
    threaded = ingest_poses(video, tmp_path / "t", monkeypatch, True, imu)
    inline = ingest_poses(video, tmp_path / "i", monkeypatch, False, imu)
    assert sum(threaded["pose_valid"]) >= 15
    assert threaded == inline
    assert not vo_threads()


@pytest.mark.slow
def test_a_10_bit_video_is_fed_the_same_way(tmp_path, monkeypatch):
    """Frames without an 8-bit Y plane are converted before they are queued; the poses do not change."""
    from tests.ingest.test_decode import write_video

    (tmp_path / "v").mkdir()
    video = write_video(tmp_path / "v" / "hevc.mp4", 30, 160, 120, codec="libx265", pix_fmt="yuv420p10le")
    threaded = ingest_poses(video, tmp_path / "t", monkeypatch, True, False)
    inline = ingest_poses(video, tmp_path / "i", monkeypatch, False, False)
    assert len(threaded["pose_valid"]) == 15 and threaded == inline


class _FailingVO:
    """Stands in for an odometry: takes two frames, then fails like a bad frame would, in its
    tracking (``observe``) or in its state machine (``add_observation``)."""

    class tracker:
        @staticmethod
        def wants(kept):
            return True

    def __init__(self, where: str):
        self.where, self.tracked, self.seen, self.closed = where, [], [], False

    def observe(self, gray, time, kept):
        if self.where == "tracking" and len(self.tracked) == 2:
            raise ValueError("VO frame (48, 64) does not match the camera 240x320")
        self.tracked.append(time)
        return time

    def add_observation(self, time):
        if self.where == "state machine" and len(self.seen) == 2:
            raise ValueError("no map: the state machine fell over")
        self.seen.append(time)

    def close(self):
        self.closed = True


@pytest.mark.parametrize("where,message", [("tracking", "does not match the camera"),
                                           ("state machine", "state machine fell over")])
def test_an_error_on_a_vo_thread_reaches_the_decoder_and_the_threads_end(where, message):
    frame = av.VideoFrame.from_ndarray(np.zeros((48, 64, 3), np.uint8), format="rgb24").reformat(format="yuv420p")
    vo = _FailingVO(where)
    feeder = VOFeeder(vo, (64, 48), None, "vo", threaded=True)
    with pytest.raises(ValueError, match=message):
        for i in range(50):  # the error surfaces a few frames later, or at the latest in poses()
            feeder(frame, i / 10, True)
        feeder.poses(np.arange(50) / 10)
    feeder.close()
    assert vo.closed and not vo_threads()
    if where == "tracking":  # what was tracked before may or may not have been posed: it is lost anyway
        assert vo.tracked == [0.0, 0.1] and vo.seen == [0.0, 0.1][:len(vo.seen)]
    else:  # after the error, tracking stopped too: it only drained what the queues held
        assert vo.seen == [0.0, 0.1] and len(vo.tracked) <= 3 + QUEUE_OBSERVATIONS + 1


@pytest.mark.parametrize("imu", [True, False])
def test_a_recording_that_fails_mid_decode_leaves_no_vo_thread(video, tmp_path, monkeypatch, imu):
    def broken(*args, **kwargs):
        yield from ()
        raise RuntimeError("decoder fell over")

    monkeypatch.setattr("playful.ingest.pipeline.kept_frames", broken)
    summary = ingest(IngestConfig(videos=video, out=tmp_path / "c", fps=5, size=64, poses="vo", workers=1,
                                  vo_imu=imu))
    (row,) = summary.rows
    assert row.status == "error" and "decoder fell over" in row.error
    assert not vo_threads()


@pytest.mark.slow
def test_the_lens_approximation_follows_whether_the_video_is_a_gopros(tmp_path, gopro_dir, monkeypatch):
    import shutil

    from playful.ingest.calibration import OTHER_FOCAL_PER_DIAGONAL
    from tests.ingest.test_decode import write_video

    cams = []
    init = VOFeeder.__init__
    monkeypatch.setattr(VOFeeder, "__init__",
                        lambda self, vo, *a, **k: (cams.append(vo.cam), init(self, vo, *a, **k))[1])
    (tmp_path / "v").mkdir()
    write_video(tmp_path / "v" / "phone.mp4", 10, 160, 90)  # no gpmd track, no calibration
    shutil.copy(gopro_dir / "karma.mp4", tmp_path / "v")
    summary = ingest(IngestConfig(videos=tmp_path / "v", out=tmp_path / "c", fps=5, size=64, poses="vo", workers=1))
    assert all(r.status == "ok" for r in summary.rows)
    phone, karma = sorted(cams, key=lambda c: c.width)
    assert (phone.model, karma.model) == ("pinhole", "fisheye")
    assert phone.focal == pytest.approx(OTHER_FOCAL_PER_DIAGONAL * np.hypot(160, 90))
    hfov = 2 * np.degrees(np.arctan(80 / phone.focal))
    assert 71 < hfov < 73  # a phone's 26 mm-equivalent main camera across 16:9


@pytest.mark.parametrize(("vo_imu", "vo_fps", "rate", "label"),
                         [(True, None, 15.0, "vo+imu"), (False, None, 10.0, "vo"), (False, 12.0, 12.0, "vo")])
def test_the_tracking_rate_follows_whether_vo_has_imu_rotations(gopro_dir, tmp_path, vo_imu, vo_fps, rate, label):
    """A 29.97 fps GoPro file: VO tracks at most 15 frames a second with IMU rotations, 10 without
    (the more accurate rate there: VO_FPS_NO_IMU's comment), or at the rate asked for."""
    import shutil

    from playful.ingest.decode import probe
    from playful.ingest.discover import discover
    from playful.ingest.frame_telemetry import recording_telemetry

    (tmp_path / "v").mkdir()
    shutil.copy(gopro_dir / "karma.mp4", tmp_path / "v")
    (rec,) = discover(tmp_path / "v")
    info = probe(rec.paths)
    config = IngestConfig(videos=tmp_path / "v", out=tmp_path / "c", poses="vo", vo_imu=vo_imu, vo_fps=vo_fps)
    feeder = VOFeeder.create(rec, info, config, recording_telemetry(rec.paths, info.chapter_offsets))
    feeder.close()
    assert info.fps == pytest.approx(29.97, abs=0.01)
    assert (feeder.track_fps, feeder.label) == (rate, label)


@pytest.mark.slow
def test_a_bundle_adjustment_that_fails_is_the_recordings_error_and_leaves_no_thread(tmp_path_factory, tmp_path,
                                                                                      monkeypatch):
    """12 s: the first window is adjusted while the recording decodes, and fails there."""
    video = play_video(tmp_path_factory.mktemp("feeder_long"), seconds=12, seed=5, env="garage")

    def broken(*args, **kwargs):
        raise RuntimeError("bundle adjustment fell over")

    monkeypatch.setattr("playful.ingest.vo.refine.adjust_window", broken)
    blas = {d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"}
    summary = ingest(IngestConfig(videos=video, out=tmp_path / "c", fps=5, size=64, poses="vo", workers=1,
                                  vo_imu=False))
    (row,) = summary.rows
    assert row.status == "error" and "bundle adjustment fell over" in row.error and str(video) in row.error
    assert not (tmp_path / "c" / "frames").exists() or not list((tmp_path / "c" / "frames").iterdir())
    assert not vo_threads()
    assert {d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"} == blas  # given back
