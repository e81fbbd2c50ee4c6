"""The lens check: a camera model that does not fit the video is named in the ingest summary and lowers
``pose_quality``; the right one passes silently, and the check never changes a pose."""

from __future__ import annotations

import json

import av
import numpy as np
import pyarrow.parquet as pq
import pytest

from playful.ingest import IngestConfig, ingest
from playful.ingest import catalog as cat
from playful.ingest.calibration import load_calibration
from playful.ingest.vo import VisualOnlyOdometry, VOTrack, lens, lifecycle
from tests.ingest.helpers import play_video


@pytest.fixture(scope="module")
def pinhole_room(tmp_path_factory):
    """A 10 s pinhole play recording (90 deg) with its right calibration beside it, and a fisheye
    calibration of the same focal length (a Wide lens profile given for a Linear video)."""
    root = tmp_path_factory.mktemp("lens")
    video = play_video(root / "videos", seconds=10, seed=1, env="kitchen")
    cam = load_calibration(video.with_suffix(".intrinsics.json"))
    wrong = root / "wide.json"
    wrong.write_text(json.dumps({"width": cam.width, "height": cam.height, "model": "fisheye",
                                 "camera_matrix": cam.K.tolist(), "dist_coeffs": [0.0, 0.0, 0.0, 0.0]}))
    with av.open(str(video)) as container:
        frames = [(f.to_ndarray(format="gray"), float(f.time)) for f in container.decode(video=0)]
    return video, wrong, cam, frames


def _ingest(tmp_path, video, calib=None, imu=True):
    summary = ingest(IngestConfig(videos=video.parent.parent, out=tmp_path / "cat", fps=5, size=64, poses="vo",
                                  calib=calib, workers=1, vo_imu=imu))
    (row,) = summary.rows
    assert row.status == "ok" and row.pose_source == ("vo+imu" if imu else "vo")
    quality = pq.read_table(cat.frames_path(tmp_path / "cat", row.id)).column("pose_quality").to_pylist()
    return row, [q for q in quality if q is not None]


@pytest.mark.slow
@pytest.mark.parametrize("imu", [True, False])
def test_a_fisheye_calibration_on_a_pinhole_video_is_named(pinhole_room, tmp_path, caplog, imu):
    video, wrong, _, _ = pinhole_room
    row, quality = _ingest(tmp_path, video, calib=wrong, imu=imu)
    (warning,) = row.warnings
    assert str(video) in warning and "epipolar error" in warning and "--calib" in warning, warning
    assert any(warning in r.getMessage() for r in caplog.records)
    assert quality and max(quality) <= lens.WRONG_QUALITY


@pytest.mark.slow
@pytest.mark.parametrize("imu", [True, False])
def test_the_right_calibration_gives_no_warning(pinhole_room, tmp_path, imu):
    video, _, _, _ = pinhole_room
    row, quality = _ingest(tmp_path, video, imu=imu)
    assert not row.warnings
    assert max(quality) > lens.WRONG_QUALITY


def _vo(cam, frames) -> VOTrack:
    vo = VisualOnlyOdometry(cam)
    for gray, t in frames:
        vo.add(gray, t)
    return vo.finish()


@pytest.mark.slow
def test_without_imu_the_bundle_adjustment_tells_the_wrong_lens(pinhole_room):
    _, _, cam, frames = pinhole_room
    right, wrong = _vo(cam, frames).lens, _vo(lens.other_model(cam), frames).lens
    assert not right.wrong and wrong.wrong, (right, wrong)
    assert wrong.bundle_px > lens.BUNDLE_PX > right.bundle_px


@pytest.mark.slow
def test_the_check_changes_no_pose(pinhole_room, monkeypatch):
    _, _, cam, frames = pinhole_room
    checked = _vo(cam, frames)
    monkeypatch.setattr(lens.LensSampler, "offer", lambda self, ids, pts, R_imu: None)
    monkeypatch.setattr(lifecycle, "lens_fit", lambda *args: None)
    plain = _vo(cam, frames)
    assert plain.lens is None and checked.lens is not None
    np.testing.assert_array_equal(checked.T_wc, plain.T_wc)
    np.testing.assert_array_equal(checked.quality, plain.quality)


def test_the_verdict_and_its_message():
    right = lens.LensFit(8, 0.6, 4.0, "fisheye", 0.3, None, imu=True)
    wrong = lens.LensFit(8, 4.0, 0.6, "pinhole", 4.0, None, imu=True)
    few = lens.LensFit(lens.MIN_PAIRS - 1, 4.0, 0.6, "pinhole", None, None, imu=True)
    assert not right.wrong and wrong.wrong and not few.wrong
    assert (right.quality_factor, wrong.quality_factor) == (1.0, lens.WRONG_QUALITY)
    no_imu = lens.LensFit(8, 1.2, 1.0, "pinhole", None, lens.BUNDLE_PX * 2)
    assert no_imu.wrong and not lens.LensFit(8, 1.0, 1.2, "pinhole", None, lens.BUNDLE_PX * 2).wrong

    class Cam:
        model, source = "fisheye", "wide.json"

    assert lens.lens_warning(right, Cam, "a.mp4") is None
    text = lens.lens_warning(wrong, Cam, "a.mp4")
    assert text.startswith("a.mp4: the fisheye camera model (wide.json)") and "--calib" in text
    assert "4.00 px read as fisheye, 0.60 px read as pinhole" in text
