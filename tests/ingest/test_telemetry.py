"""Telemetry streams: agreement with GoPro's parser, MP4 round trips, and the axis convention."""

from __future__ import annotations

import logging

import av
import cv2
import numpy as np
import pytest

from playful import geometry
from playful.ingest import camera_axes, gpmf, telemetry
from playful.ingest.gpmf import GPMFError
from playful.ingest.telemetry import (
    Payload, SensorSeries, TelemetryFileError, add_gpmd_stream, decode_payloads,
    encode_payloads, mux_payloads, read_gpmd_payloads, read_telemetry)

FILES = ("karma.mp4", "max-heromode.mp4")
CHECKED = ("ACCL", "GYRO", "CORI", "GRAV", "GPS5", "GPS9", "IORI", "MAGN", "SHUT")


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


# ---- agreement with the reference parser on the real files -------------------------


@pytest.mark.parametrize("name", FILES)
def test_streams_match_reference_parser(gopro_dir, ref_extract, name):
    path = gopro_dir / name
    tel = read_telemetry(path)
    for fourcc in sorted(set(CHECKED) | set(tel.series)):
        ref_values, ref_times = ref_extract(path, fourcc)
        ours = tel.series.get(fourcc)
        if ours is None:
            assert ref_values.size == 0, f"{name} {fourcc}: only the reference has it"
            continue
        assert ref_values.shape == ours.values.shape, f"{name} {fourcc}"
        np.testing.assert_allclose(ours.values, ref_values, rtol=0, atol=1e-4)
        np.testing.assert_allclose(ours.times, ref_times, rtol=0, atol=1e-6)
    present = {f for f in ("ACCL", "GYRO", "CORI", "GRAV", "GPS5") if f in tel.series}
    assert present == ({"ACCL", "GYRO"} if name == "karma.mp4" else
                       {"ACCL", "GYRO", "CORI", "GRAV", "GPS5"})


def test_real_file_facts(gopro_dir):
    karma = read_telemetry(gopro_dir / "karma.mp4")
    assert (karma.device_name, karma.payloads) == ("Camera", 13)
    assert karma.series["ACCL"].values.shape == (2397, 3)
    assert karma.series["GYRO"].values.shape == (4795, 3)
    assert karma.series["ACCL"].units == "m/s²"
    assert karma.series["GYRO"].name == "Gyroscope (z,x,y)"
    assert karma.series["KBAT"].device == "GoPro Karma v1.0"
    mx = read_telemetry(gopro_dir / "max-heromode.mp4")
    assert (mx.device_name, mx.payloads) == ("GoPro Max", 11)
    shapes = {k: mx.series[k].values.shape
              for k in ("ACCL", "GYRO", "CORI", "GRAV", "GPS5", "MAGN")}
    assert shapes == {"ACCL": (2082, 3), "GYRO": (2082, 3), "CORI": (316, 4), "GRAV": (316, 3),
                      "GPS5": (191, 5), "MAGN": (260, 4)}
    assert mx.series["GPS5"].units == "deg,deg,m,m/s,m/s"
    np.testing.assert_allclose(mx.series["GPS5"].values[0], [33.12677, -117.3273436, -22.959,
                                                             1.046, 1.0])


def test_payload_times_come_from_the_container(gopro_dir, raw_payloads):
    karma = read_gpmd_payloads(gopro_dir / "karma.mp4")
    assert [round(p.start, 6) for p in karma] == [round(1.001 * i, 6) for i in range(13)]
    assert {p.duration for p in karma} == {1.001}
    assert karma[0].data == raw_payloads["karma"]  # karma.raw is this file's first payload
    mx = read_gpmd_payloads(gopro_dir / "max-heromode.mp4")
    assert len(mx) == 11 and mx[-1].duration == pytest.approx(0.533)


def test_timing_rule_by_hand(gopro_dir):
    mx = read_telemetry(gopro_dir / "max-heromode.mp4").series["ACCL"]
    # STMP path: (ACCL STMP 80577 us - SHUT STMP 85608 us) is the first sample's time
    expect = np.arange(198) * 1.001 / 198 + (80577 - 85608) / 1e6
    np.testing.assert_allclose(mx.times[:198], expect, rtol=0, atol=1e-12)
    # No STMP (HERO5): intercept of cumulative samples against payload end times
    payloads = read_gpmd_payloads(gopro_dir / "karma.mp4")
    counts = [next(k.repeat for _, k in gpmf.walk(gpmf.parse(p.data)) if k.key == "ACCL")
              for p in payloads]
    x, y = np.array([p.start + p.duration for p in payloads]), np.cumsum(counts)
    slope, intercept = np.polyfit(x, y, 1)
    accl = read_telemetry(gopro_dir / "karma.mp4").series["ACCL"]
    assert accl.times[0] == pytest.approx(-intercept / slope, abs=1e-9)
    assert accl.times[0] == pytest.approx(-0.1352301662, abs=1e-9)


# ---- files without telemetry and broken files ----------------------------------------


def test_file_without_gpmd_track(tmp_path):
    path = tmp_path / "plain.mp4"
    write_mp4(path, [], seconds=0.2, gpmd=False)
    assert read_telemetry(path) is None
    with pytest.raises(TelemetryFileError, match="plain.mp4: no GoPro gpmd telemetry track"):
        read_gpmd_payloads(path)


def test_not_a_video_names_the_file(tmp_path):
    path = tmp_path / "notes.mp4"
    path.write_text("not a video\n" * 20)
    with pytest.raises(TelemetryFileError, match="notes.mp4: cannot open as a media container"):
        read_telemetry(path)
    with pytest.raises(TelemetryFileError, match="missing.mp4"):
        read_telemetry(tmp_path / "missing.mp4")
    wav = tmp_path / "tone.wav"
    with av.open(str(wav), "w") as out:
        audio = out.add_stream("pcm_s16le", rate=8000, layout="mono")
        frame = av.AudioFrame.from_ndarray(np.zeros((1, 800), np.int16), format="s16",
                                           layout="mono")
        frame.sample_rate = 8000
        out.mux(audio.encode(frame))
        out.mux(audio.encode(None))
    with pytest.raises(TelemetryFileError, match="tone.wav: not a video"):
        read_telemetry(wav)


def test_corrupt_payload_names_file_payload_and_offset(tmp_path):
    good = encode_payloads(imu_series(), duration=2.0)
    bad = bytearray(good[1].data)
    bad[8:12] = b"\xff\x00\x00\x01"  # first child of DEVC: no longer a FourCC
    path = tmp_path / "broken.mp4"
    write_mp4(path, [good[0], Payload(1.0, 1.0, bytes(bad))], seconds=2.0)
    with pytest.raises(GPMFError, match=r"broken.mp4 payload 1: byte 8: invalid FourCC"):
        read_telemetry(path)


# ---- writing -------------------------------------------------------------------------------


def test_mp4_round_trip_with_video_ours_and_reference(tmp_path, ref_extract):
    series = imu_series(2.0)
    payloads = encode_payloads(series, duration=2.0)
    assert [(p.start, p.duration) for p in payloads] == [(0.0, 1.0), (1.0, 1.0)]
    path = tmp_path / "synth.mp4"
    write_mp4(path, payloads, seconds=2.0)
    with av.open(str(path)) as c:
        assert c.streams.data[0].metadata["handler_name"] == "GoPro MET"
        assert c.streams.video[0].frames == 60
    tel = read_telemetry(path)
    assert (tel.device_name, tel.payloads) == ("playful synth", 2)
    steps = {"ACCL": 418, "GYRO": 939, "CORI": 32767, "GRAV": 32767}
    for s in series:
        got = tel.series[s.fourcc]
        assert (got.name, got.units) == (s.name, s.units)
        assert np.abs(got.values - s.values).max() <= 0.5 / steps[s.fourcc] + 1e-12
        np.testing.assert_allclose(got.times, s.times, rtol=0, atol=1e-9)
        ref_values, ref_times = ref_extract(path, s.fourcc)
        np.testing.assert_allclose(ref_values, got.values, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ref_times, got.times, rtol=0, atol=1e-9)


def test_encoded_stream_layout():
    (devc,) = gpmf.parse(encode_payloads(imu_series(2.0), duration=2.0)[1].data)
    assert [k.key for k in devc.children] == ["DVID", "DVNM", "STRM", "STRM", "STRM", "STRM"]
    accl = devc.children[2]
    assert [k.key for k in accl.children] == ["STMP", "TSMP", "STNM", "SIUN", "SCAL", "ACCL"]
    assert gpmf.decode_numeric(accl.find("STMP")).item() == telemetry.STMP_EPOCH_US + 1_000_000
    assert gpmf.decode_numeric(accl.find("TSMP")).item() == 400  # total including this payload
    assert accl.find("SIUN").data == "m/s²".encode("latin-1")
    assert (accl.find("ACCL").type, accl.find("ACCL").struct_size) == ("s", 6)
    cori = devc.children[4]
    assert cori.find("SCAL").data == (32767).to_bytes(2, "big")
    assert (cori.find("CORI").repeat, cori.find("CORI").struct_size) == (30, 8)


def test_orin_timo_and_shutter_time_base(tmp_path, ref_extract):
    t = 0.0025 + np.arange(600) / 200  # IMU starts 2.5 ms after the recording
    shut_t = 0.010 + np.arange(90) / 30
    accl = SensorSeries("ACCL", "Accelerometer", "m/s²", t, np.stack([t, -t, 9.8 + 0 * t], 1))
    shut = SensorSeries("SHUT", "Exposure time", "s", shut_t, np.full((90, 1), 0.004))
    payloads = encode_payloads([accl, shut], duration=3.0, orin="YxZ")
    strm = gpmf.parse(payloads[0].data)[0].children[2]
    assert gpmf.decode_strings(strm.find("ORIN")) == ("YxZ",)
    stored = gpmf.decode_numeric(strm.find("ACCL"))[0] / 418
    np.testing.assert_allclose(stored, [9.8, 0.0025, 0.0025], atol=0.5 / 418)  # (Y, -X, Z)
    assert gpmf.decode_numeric(strm.find("TIMO")).item() == pytest.approx(-0.0025 - 0.0075)
    path = tmp_path / "timo.mp4"
    write_mp4(path, payloads, seconds=3.0)
    tel = read_telemetry(path)
    np.testing.assert_allclose(tel.series["ACCL"].values, accl.values, atol=0.5 / 418)
    np.testing.assert_allclose(tel.series["ACCL"].times, t, atol=1e-6)
    np.testing.assert_allclose(tel.series["SHUT"].times, shut_t, atol=1e-6)
    for fourcc in ("ACCL", "SHUT"):
        ref_values, ref_times = ref_extract(path, fourcc)
        np.testing.assert_allclose(ref_values, tel.series[fourcc].values, atol=1e-12)
        np.testing.assert_allclose(ref_times, tel.series[fourcc].times, atol=1e-9)


def test_float_fallback_and_per_element_units():
    t = np.arange(20) / 10
    temp = SensorSeries("TEMP", "Board", "degC,✓", t, np.stack([20 + t, t / 3], 1))
    (got,) = decode_payloads(encode_payloads([temp], duration=2.0)).values()
    assert got.units == "degC,✓" and got.name == "Board"
    np.testing.assert_array_equal(got.values, temp.values.astype(np.float32))
    np.testing.assert_allclose(got.times, t, atol=1e-9)


def test_encode_rejects_bad_series():
    t = np.arange(10) / 200
    with pytest.raises(ValueError, match="ACCL: values up to 100 exceed"):
        encode_payloads([SensorSeries("ACCL", "", "", t, np.full((10, 3), 100.0))], duration=1)
    with pytest.raises(ValueError, match="CORI: 3 elements per sample, expected 4"):
        encode_payloads([SensorSeries("CORI", "", "", t, np.zeros((10, 3)))], duration=1)
    with pytest.raises(ValueError, match="orin 'XXY'"):
        encode_payloads([SensorSeries("GYRO", "", "", t, np.zeros((10, 3)))], duration=1,
                        orin="XXY")
    with pytest.raises(ValueError, match="not sorted"):
        encode_payloads([SensorSeries("GYRO", "", "", t[::-1], np.zeros((10, 3)))], duration=1)
    with pytest.raises(ValueError, match="must be positive"):
        encode_payloads([], duration=1, payload_seconds=0)


def test_timing_the_format_cannot_carry_is_logged(caplog):
    t = np.arange(1.5, 3.0, 0.005)  # starts mid-payload: the reference's rate check fails
    series = SensorSeries("ACCL", "", "", t, np.zeros((len(t), 3)))
    with caplog.at_level(logging.WARNING, logger="playful.ingest.telemetry"):
        encode_payloads([series], duration=3.0)
    assert "ACCL: payload timing reproduces sample times only to" in caplog.text


# ---- the axis convention, checked on the real files --------------------------------------


def test_accelerometer_at_rest_points_up(gopro_dir):
    for name in FILES:
        accl = read_telemetry(gopro_dir / name).series["ACCL"]
        mean = camera_axes.imu_to_opencv(accl.values).mean(0)
        assert mean[1] < -9.0 and abs(mean[0]) < 1.0 and abs(mean[2]) < 1.5, (name, mean)


def test_grav_is_low_passed_accelerometer_in_opencv(gopro_dir):
    s = read_telemetry(gopro_dir / "max-heromode.mp4").series
    accl = camera_axes.imu_to_opencv(s["ACCL"].values)
    lp = np.array([accl[np.abs(s["ACCL"].times - t) < 0.25].mean(0) for t in s["GRAV"].times])
    down = -lp / np.linalg.norm(lp, axis=1, keepdims=True)
    grav = camera_axes.grav_to_opencv(s["GRAV"].values)
    assert np.degrees(np.arccos(np.clip((down * grav).sum(1), -1, 1))).mean() < 2.5
    assert grav.mean(0)[1] > 0.98  # upright camera: gravity along +y (down)


def test_cori_is_world_to_camera_in_opencv_axes(gopro_dir):
    s = read_telemetry(gopro_dir / "max-heromode.mp4").series
    q_wc = camera_axes.cori_to_world_from_camera(s["CORI"].values)
    r_wc = geometry.quat_to_matrix(q_wc)
    grav = camera_axes.grav_to_opencv(s["GRAV"].values)
    g_world = r_wc[0] @ grav[0]
    predicted = np.einsum("nji,j->ni", r_wc, g_world)  # R_cw g_w
    err = np.degrees(np.arccos(np.clip((predicted * grav).sum(1), -1, 1)))
    assert err.mean() < 2.5 and err.max() < 4.0
    wrong = np.einsum("nij,j->ni", r_wc, g_world)  # the opposite convention
    assert np.degrees(np.arccos(np.clip((wrong * grav).sum(1), -1, 1))).max() > 15


def test_cori_matches_integrated_gyro(gopro_dir):
    s = read_telemetry(gopro_dir / "max-heromode.mp4").series
    gyro, cori = s["GYRO"], s["CORI"]
    w = camera_axes.imu_to_opencv(gyro.values)
    dt = np.diff(gyro.times, append=2 * gyro.times[-1] - gyro.times[-2])
    r_cw = geometry.quat_to_matrix(geometry.wxyz_to_xyzw(cori.values[0]))
    k, errs = 0, []
    for i in range(1, len(cori.times)):
        while k < len(gyro.times) and gyro.times[k] < cori.times[i]:
            if gyro.times[k] >= cori.times[0]:
                r_cw = geometry.rotvec_to_matrix(-w[k] * dt[k]) @ r_cw  # dR_cw = -[w] R_cw
            k += 1
        q = cori.values[i] / np.linalg.norm(cori.values[i])
        ref = geometry.quat_to_matrix(geometry.wxyz_to_xyzw(q))
        errs.append(np.degrees(np.linalg.norm(geometry.matrix_to_rotvec(ref.T @ r_cw))))
    assert np.mean(errs) < 0.5 and np.max(errs) < 2.0


def test_karma_forward_acceleration_is_minus_y(gopro_dir):
    """Drone log (LNED velocity, ATTD yaw) vs the camera accelerometer's forward axis."""
    s = read_telemetry(gopro_dir / "karma.mp4").series
    lned, attd, accl = s["LNED"].values, s["ATTD"].values, s["ACCL"]
    yaw = np.interp(lned[:, 0], attd[:, 0], np.unwrap(attd[:, 3]))
    a_north, a_east = np.gradient(lned[:, 4], lned[:, 0]), np.gradient(lned[:, 5], lned[:, 0])
    a_forward = a_north * np.cos(yaw) + a_east * np.sin(yaw)
    cv = camera_axes.imu_to_opencv(accl.values)
    z = np.array([cv[np.abs(accl.times - t) < 0.3, 2].mean() for t in s["LNED"].times])
    slope = np.polyfit(a_forward, z, 1)[0]
    assert np.corrcoef(a_forward, z)[0, 1] > 0.9 and 0.8 < slope < 1.25


def test_yaw_gyro_moves_the_image_sideways(gopro_dir):
    """HERO5 on a gimbal: image x-flow = -f * gyro_y (OpenCV), f > 0."""
    path = gopro_dir / "karma.mp4"
    with av.open(str(path)) as c:
        frames = [(float(f.pts * f.time_base), f.to_ndarray(format="gray")[::2, ::2])
                  for f in c.decode(video=0)]
    gyro = read_telemetry(path).series["GYRO"]
    flow, rate = [], []
    for (t0, a), (t1, b) in zip(frames[:-1], frames[1:]):
        p0 = cv2.goodFeaturesToTrack(a, 200, 0.01, 5)
        p1, ok, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None)
        m, _ = cv2.estimateAffinePartial2D(p0[ok == 1], p1[ok == 1])
        flow.append(m[0, 2] / (t1 - t0))
        near = np.abs(gyro.times - (t0 + t1) / 2) < 0.02
        rate.append(camera_axes.imu_to_opencv(gyro.values[near]).mean(0))
    rate = np.array(rate)
    assert np.corrcoef(flow, rate[:, 1])[0, 1] < -0.85  # dx/dt = -f * w_y


def test_raw_order_for_files_without_orin(raw_payloads):
    """imu_to_opencv(raw, raw_order=ORIN) equals the mapping of the reference's ORIN output."""
    raw = raw_payloads["hero6+ble"]
    decoded = decode_payloads([Payload(0.0, 1.0, raw)])["ACCL"].values
    strm = [c for c in gpmf.parse(raw)[0].children if c.find("ACCL")][0]
    unscaled = gpmf.decode_numeric(strm.find("ACCL")) / 418
    np.testing.assert_allclose(camera_axes.imu_to_opencv(unscaled, raw_order="YxZ"),
                               camera_axes.imu_to_opencv(decoded), atol=1e-12)
    with pytest.raises(ValueError, match="raw_order"):
        camera_axes.imu_to_opencv(unscaled, raw_order="XY")


def test_writer_side_inverses():
    rng = np.random.default_rng(3)
    v = rng.normal(size=(5, 3))
    np.testing.assert_allclose(camera_axes.imu_to_opencv(camera_axes.opencv_to_imu(v)), v)
    q = geometry.quat_normalize(rng.normal(size=(5, 4)))
    cori = camera_axes.cori_from_world_from_camera(q)
    np.testing.assert_allclose(camera_axes.cori_to_world_from_camera(cori), q, atol=1e-12)
    # upright camera at rest: +g along GoPro Z, the first of (Z, X, Y)
    np.testing.assert_allclose(camera_axes.opencv_to_imu([[0.0, -9.8, 0.0]]), [[9.8, 0, 0]])
