"""Per-frame telemetry features against the synthetic world's truth and on real GoPro files."""

from __future__ import annotations

import logging
from pathlib import Path

import av
import numpy as np
import pytest

from playful.geometry import matrix_to_rotvec, quat_to_matrix
from playful.ingest.frame_telemetry import (
    JoinedTelemetry,
    Stream,
    _udta_minf,
    frame_features,
    gravity_from_accel,
    recording_telemetry,
)
from playful.gopro.gpmd_writer import encode_payloads
from playful.synth import SynthConfig, synth
from tests.ingest.helpers import imu_series, write_mp4


def make(out: Path, **options) -> Path:
    synth(SynthConfig(out=out, recordings=1, fps=10, env=("kitchen",), workers=1, **options))
    return out / "kitchen"


@pytest.fixture(scope="module")
def plain(tmp_path_factory) -> Path:
    return make(tmp_path_factory.mktemp("plain"), seconds=3)


@pytest.fixture(scope="module")
def chaptered(tmp_path_factory) -> Path:
    return make(tmp_path_factory.mktemp("chaptered"), seconds=2.5, chapter_seconds=1.0)


def chapters(folder: Path) -> tuple[list[Path], list[float]]:
    """Chapter paths and offsets, the offsets from the decoded video durations."""
    paths = sorted(folder.glob("GX*.MP4"))
    lengths = []
    for p in paths:
        with av.open(str(p)) as c:
            v = c.streams.video[0]
            lengths.append(float(v.frames / v.average_rate))
    return paths, list(np.cumsum([0.0] + lengths[:-1]))


def truth(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """TUM times (N,) and camera-to-world rotations (N, 3, 3)."""
    rows = np.loadtxt(folder / "GX010001.tum")
    return rows[:, 0], quat_to_matrix(rows[:, 4:8])


def check_against_truth(folder: Path):
    joined = recording_telemetry(*chapters(folder))
    t, R = truth(folder)
    f = frame_features(joined, t)
    # orientation: R_c0^T R_ci
    rel = np.swapaxes(R[:1], -1, -2) @ R
    err = matrix_to_rotvec(np.swapaxes(quat_to_matrix(f.imu_orientation), -1, -2) @ rel)
    assert np.degrees(np.linalg.norm(err, axis=1)).max() < 0.05
    # gravity: R_ci^T (0, 0, -1)
    np.testing.assert_allclose(f.gravity, np.einsum("nji,j->ni", R, [0, 0, -1.0]), atol=1e-3)
    # mean body rate over a frame interval ~ rotation between frames / dt
    rate = matrix_to_rotvec(np.swapaxes(R[:-1], -1, -2) @ R[1:]) / np.diff(t)[:, None]
    diff = np.linalg.norm(f.gyro_mean[:-1] - rate, axis=1)
    assert diff.sum() / np.linalg.norm(rate, axis=1).sum() < 0.03
    assert diff.max() < 0.02  # rad/s
    assert np.all(f.imu_samples == 20)  # 200 Hz, 10 fps; the last interval too
    # specific force along gravity: -9.8 give or take the hand's acceleration
    np.testing.assert_allclose(np.sum(f.accel_mean * f.gravity, axis=1), -9.81, atol=0.5)
    assert np.all(np.isfinite(f.gyro_std) & np.isfinite(f.accel_std))
    assert f.camera_model == "playful synth"
    return f


def test_synthetic_features_match_truth(plain):
    f = check_against_truth(plain)
    assert f.imu_orientation.shape == (30, 4) and f.imu_samples.dtype == np.int64


def test_chapters_join_to_one_timeline(chaptered, tmp_path):
    paths, _ = chapters(chaptered)
    assert [p.name for p in paths] == ["GX010001.MP4", "GX020001.MP4", "GX030001.MP4"]
    f = check_against_truth(chaptered)
    # the same recording without chapters gives the same features
    single = make(tmp_path, seconds=2.5)
    g = frame_features(recording_telemetry(*chapters(single)), truth(single)[0])
    for name in ("imu_orientation", "gravity", "gyro_mean", "accel_mean", "imu_samples"):
        np.testing.assert_allclose(getattr(f, name), getattr(g, name), atol=1e-3, err_msg=name)


def test_frames_outside_the_telemetry_are_nan(plain):
    f = frame_features(recording_telemetry(*chapters(plain)), np.array([-1.0, 1.0, 1.1, 10.0]))
    for a in (f.imu_orientation, f.gravity, f.gyro_mean, f.accel_mean):
        assert np.isnan(a[[0, 3]]).all() and np.isfinite(a[[1, 2]]).all()
    assert f.imu_samples.tolist() == [0, 20, 380, 0]  # [1.1, 10) holds the rest of the IMU


def test_frames_just_outside_the_imu_span_take_its_samples():
    # a file without STMP times its IMU by a fitted line, good to tens of ms: a frame 20 ms before
    # the first sample still gets the samples of its interval, one 70 ms before gets none
    times = 0.012 + np.arange(200) / 200
    s = Stream(times, np.tile([0.0, -9.8, 0.0], (200, 1)))
    joined = JoinedTelemetry(("made up",), s, s, None, None, None)
    near = frame_features(joined, np.array([-0.02, 0.2]))
    assert near.imu_samples.tolist() == [38, 44]  # [-0.02, 0.2) and the last, [0.2, 0.42)
    assert np.isfinite(near.gravity).all() and np.isfinite(near.accel_mean).all()
    far = frame_features(joined, np.array([-0.07, 0.2]))
    assert far.imu_samples.tolist() == [0, 54]  # the last: [0.2, 0.47)
    assert np.isnan(far.gravity[0]).all() and np.isnan(far.accel_mean[0]).all()


def test_chapter_without_telemetry_leaves_a_nan_gap(chaptered, tmp_path):
    paths, offsets = chapters(chaptered)
    bare = tmp_path / "GX020001.MP4"
    write_mp4(bare, [], seconds=1.0, fps=10, gpmd=False)
    joined = recording_telemetry([paths[0], bare, paths[2]], offsets)
    f = frame_features(joined, np.arange(25) / 10)
    gap = (np.arange(25) >= 10) & (np.arange(25) < 20)
    assert np.isnan(f.imu_orientation[gap]).all() and np.isfinite(f.imu_orientation[~gap]).all()
    assert np.isnan(f.gravity[gap]).all() and (f.imu_samples[gap] == 0).all()
    assert joined.sources == (str(paths[0]), str(paths[2]))


def test_video_without_gpmd_gives_none(tmp_path):
    path = tmp_path / "plain.mp4"
    write_mp4(path, [], seconds=0.5, gpmd=False)
    assert recording_telemetry([path], [0.0]) is None
    with pytest.raises(ValueError, match="chapter_offsets"):
        recording_telemetry([path], [0.0, 1.0])


def test_cori_restart_per_chapter_is_logged(tmp_path, caplog):
    paths = []
    for i in (1, 2):  # each chapter's CORI starts at identity and turns 23° in 1 s
        paths.append(tmp_path / f"GX0{i}0001.MP4")
        write_mp4(paths[-1], encode_payloads(imu_series(1.0), duration=1.0), seconds=1.0)
    with caplog.at_level(logging.WARNING, "playful.ingest.frame_telemetry"):
        recording_telemetry(paths, [0.0, 1.0])
    assert "GX020001.MP4: CORI restarts at identity" in caplog.text


def test_intervals_and_statistics():
    times = np.arange(100) / 100  # 100 Hz, value = sample index on every axis
    values = np.repeat(np.arange(100.0)[:, None], 3, axis=1)
    s = Stream(times, values)
    joined = JoinedTelemetry(("made up",), s, s, None, None, None)
    f = frame_features(joined, np.array([0.0, 0.1, 0.3]))
    # intervals [0, .1), [.1, .3), [.3, .45): the last spans the median spacing (0.15 s)
    assert f.imu_samples.tolist() == [10, 20, 15]
    np.testing.assert_allclose(f.gyro_mean[:, 0], [4.5, 19.5, 37.0])
    np.testing.assert_allclose(f.gyro_std[:, 0], [np.std(np.arange(n)) for n in (10, 20, 15)])
    assert np.isnan(f.imu_orientation).all()  # no CORI; gravity from ACCL:
    np.testing.assert_allclose(f.gravity, np.full((3, 3), -1 / np.sqrt(3)))
    assert f.camera_model is None
    with pytest.raises(ValueError, match="sorted"):
        frame_features(joined, np.array([0.2, 0.1]))


@pytest.mark.parametrize("name", ["karma.mp4", "max-heromode.mp4"])
def test_real_files_give_finite_features(gopro_dir, name):
    joined = recording_telemetry([gopro_dir / name], [0.0])
    t = np.arange(0.2, 10.4, 0.2)  # 5 fps, inside both files' telemetry (karma's starts at 12 ms)
    f = frame_features(joined, t)
    for a in (f.gravity, f.gyro_mean, f.gyro_std, f.accel_mean, f.accel_std):
        assert np.isfinite(a).all()
    np.testing.assert_allclose(np.linalg.norm(f.gravity, axis=1), 1.0, atol=1e-9)
    assert f.gravity[:, 1].min() > 0.9  # both cameras are about upright: gravity ~ +y
    if name == "karma.mp4":  # HERO5 on the Karma drone: ACCL and GYRO only
        assert joined.orientation is None and joined.gravity is None
        assert np.isnan(f.imu_orientation).all()  # gravity came from low-passed ACCL
        assert f.camera_model == "Camera"  # HERO5's generic DVNM, no MINF
        assert (f.imu_samples > 70).all()  # GYRO at ~400 Hz
    else:
        assert np.isfinite(f.imu_orientation).all()
        assert f.camera_model == "GoPro Max"
        assert (np.abs(f.imu_samples - 40) <= 1).all()  # ~200 Hz


def test_gravity_from_accel_agrees_with_grav(gopro_dir):
    joined = recording_telemetry([gopro_dir / "max-heromode.mp4"], [0.0])
    t = np.arange(0.0, 10.4, 0.2)
    grav = frame_features(joined, t).gravity
    fallback = gravity_from_accel(joined.accel, t)
    err = np.degrees(np.arccos(np.clip(np.sum(grav * fallback, axis=1), -1, 1)))
    assert err.mean() < 3.0 and err.max() < 10.0


def test_model_string_comes_from_udta(gopro_dir):
    assert _udta_minf(gopro_dir / "max-heromode.mp4") == "GoPro Max"
    assert _udta_minf(gopro_dir / "karma.mp4") is None
