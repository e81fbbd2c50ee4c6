"""Reading telemetry: agreement with GoPro's parser on real files, timing, bad files."""

from __future__ import annotations


import av
import numpy as np
import pytest

from playful.gopro import gpmf
from playful.gopro.gpmf import GPMFError
from playful.gopro.gpmd_writer import encode_payloads
from playful.gopro.telemetry import (
    Payload, TelemetryFileError, decode_payloads, read_gpmd_payloads, read_telemetry)
from tests.ingest.helpers import imu_series, write_mp4

FILES = ("karma.mp4", "max-heromode.mp4")
CHECKED = ("ACCL", "GYRO", "CORI", "GRAV", "GPS5", "GPS9", "IORI", "MAGN", "SHUT")



@pytest.mark.parametrize("name", FILES)
def test_streams_match_reference_parser(gopro_dir, ref_extract, name):
    path = gopro_dir / name
    tel = read_telemetry(path)
    last_counts = _last_payload_counts(path)
    for fourcc in sorted(set(CHECKED) | set(tel.series)):
        ref_values, ref_times = ref_extract(path, fourcc)
        ours = tel.series.get(fourcc)
        if ours is None:
            assert ref_values.size == 0, f"{name} {fourcc}: only the reference has it"
            continue
        assert ref_values.shape == ours.values.shape, f"{name} {fourcc}"
        np.testing.assert_allclose(ours.values, ref_values, rtol=0, atol=1e-4)
        if name == "karma.mp4" and not np.allclose(ours.times, ref_times, rtol=0, atol=1e-6):
            # a short last payload (below): the same spacing before it, all moved by one shift
            n = len(ours.times) - last_counts.get(fourcc, 0)
            shift = ours.times[:n] - ref_times[:n]
            np.testing.assert_allclose(shift, shift[0], rtol=0, atol=1e-6, err_msg=fourcc)
            assert 0 < shift[0] < 0.2, fourcc
            continue
        np.testing.assert_allclose(ours.times, ref_times, rtol=0, atol=1e-6)
    present = {f for f in ("ACCL", "GYRO", "CORI", "GRAV", "GPS5") if f in tel.series}
    assert present == ({"ACCL", "GYRO"} if name == "karma.mp4" else
                       {"ACCL", "GYRO", "CORI", "GRAV", "GPS5"})


def _last_payload_counts(path) -> dict[str, int]:
    """Samples per FourCC in the file's last gpmd payload."""
    last = read_gpmd_payloads(path)[-1]
    return {k.key: k.repeat for _, k in gpmf.walk(gpmf.parse(last.data)) if not k.nested}


def test_short_last_payload_against_the_reference(gopro_dir, ref_extract):
    path = gopro_dir / "karma.mp4"
    tel = read_telemetry(path)
    with av.open(str(path)) as c:
        video_end = float(c.streams.video[0].duration * c.streams.video[0].time_base)
    # the recording stops 67 ms into its last payload, which the container gives 1.001 s
    counts = _last_payload_counts(path)
    assert (counts["ACCL"], counts["GYRO"]) == (14, 28)
    for fourcc in ("ACCL", "GYRO"):
        n_last = counts[fourcc]
        _, ref = ref_extract(path, fourcc)
        ours = tel.series[fourcc].times
        period = np.median(np.diff(ours))
        # the reference spreads the last 70 ms over 1.001 s: gaps of 36 / 72 ms; here the rate holds
        assert np.diff(ref[-n_last:]).min() > 10 * period
        assert np.diff(ours).max() < 1.05 * period, fourcc
        assert abs(ours[-1] - video_end) < 0.05, fourcc
        # elsewhere the same spacing, all moved by the first-sample fit without the stretched end
        shift = ours[:-n_last] - ref[:-n_last]
        np.testing.assert_allclose(shift, shift[0], rtol=0, atol=1e-6)
        assert 0.14 < shift[0] < 0.155, fourcc


def test_short_last_payload_round_trips():
    series = imu_series(seconds=2.3)
    payloads = encode_payloads(series, duration=2.3)
    assert [round(p.duration, 6) for p in payloads] == [1.0, 1.0, 0.3]
    # the camera's way: the last payload gets the usual duration however early the recording stopped
    stretched = payloads[:-1] + [Payload(payloads[-1].start, 1.0, payloads[-1].data)]
    for got in (decode_payloads(payloads), decode_payloads(stretched)):
        for s in series:
            np.testing.assert_allclose(got[s.fourcc].times, s.times, rtol=0, atol=1e-9, err_msg=s.fourcc)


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
    # ... the last payload (14 samples in its 1.001 s) ending where the earlier payloads' rate puts it
    assert counts[-1] == 14
    x[-1] = payloads[-1].start + counts[-1] * sum(p.duration for p in payloads[:-1]) / sum(counts[:-1])
    slope, intercept = np.polyfit(x, y, 1)
    accl = read_telemetry(gopro_dir / "karma.mp4").series["ACCL"]
    assert accl.times[0] == pytest.approx(-intercept / slope, abs=1e-9)
    assert accl.times[0] == pytest.approx(0.012177125, abs=1e-9)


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
