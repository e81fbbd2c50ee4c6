"""Writing telemetry: payload layout, MP4 round trips read by us and by GoPro's parser."""

from __future__ import annotations

import logging

import av
import numpy as np
import pytest

from playful.gopro import gpmf, gpmd_writer
from playful.gopro.gpmd_writer import encode_payloads
from playful.gopro.telemetry import (
    SensorSeries, decode_payloads, read_telemetry)
from tests.ingest.helpers import imu_series, write_mp4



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
    assert gpmf.decode_numeric(accl.find("STMP")).item() == gpmd_writer.STMP_EPOCH_US + 1_000_000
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
    with caplog.at_level(logging.WARNING, logger="playful.gopro.telemetry"):
        encode_payloads([series], duration=3.0)
    assert "ACCL: payload timing reproduces sample times only to" in caplog.text
