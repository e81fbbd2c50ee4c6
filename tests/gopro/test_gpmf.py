"""GPMF KLV codec: exact bytes from the spec, the real raw payloads, and hostile input."""

from __future__ import annotations

import time

import numpy as np
import pytest

from playful.gopro import gpmf
from playful.gopro.gpmf import GPMFError, KLV
from playful.gopro.telemetry import Payload, decode_payloads

# The README's device example, byte by byte:
#   DEVC null 4 7 { DVID L 4 1 0x1001, DVNM c 1 6 "Camera" }
DVID = b"DVID" + b"L\x04\x00\x01" + b"\x00\x00\x10\x01"
DVNM = b"DVNM" + b"c\x01\x00\x06" + b"Camera\x00\x00"
DEVC_README = b"DEVC" + b"\x00\x04\x00\x07" + DVID + DVNM


def klv_header(key: str, typ: str, size: int, repeat: int) -> bytes:
    return key.encode() + typ.encode("latin-1") + bytes([size]) + repeat.to_bytes(2, "big")


# ---- exact bytes ---------------------------------------------------------------------


def test_encode_matches_hand_written_spec_bytes():
    assert gpmf.encode_numeric("DVID", "L", 0x1001) == DVID
    assert gpmf.encode_string("DVNM", "Camera") == DVNM
    # we write nests as GoPro cameras do (struct size 1, repeat = bytes): same content
    devc = gpmf.encode_nest("DEVC", [DVID, DVNM])
    assert devc == b"DEVC\x00\x01\x00\x1c" + DVID + DVNM
    # README padding examples: one byte -> 3 pad bytes; 15 bytes -> 1 pad byte
    assert gpmf.encode_numeric("DEMO", "b", 1) == b"DEMO" + b"b\x01\x00\x01" + b"\x01\x00\x00\x00"
    assert gpmf.encode_numeric("DEMO", "b", np.arange(15)) == (
        b"DEMO" + b"b\x01\x00\x0f" + bytes(range(15)) + b"\x00")
    # 3-axis int16: struct size 6, big-endian, padded to 32 bits
    assert gpmf.encode_numeric("ACCL", "s", [[1, -2, 3]]) == (
        b"ACCL" + b"s\x06\x00\x01" + b"\x00\x01\xff\xfe\x00\x03" + b"\x00\x00")


def test_parse_readme_device_example():
    (devc,) = gpmf.parse(DEVC_README)
    assert (devc.key, devc.nested, devc.struct_size, devc.repeat) == ("DEVC", True, 4, 7)
    dvid, dvnm = devc.children
    assert (dvid.key, dvid.type, dvid.offset) == ("DVID", "L", 8)
    assert gpmf.decode_numeric(dvid).tolist() == [[0x1001]]
    assert gpmf.decode_strings(dvnm) == ("Camera",)
    assert gpmf.encode(devc) == DEVC_README


# ---- value types ---------------------------------------------------------------------


@pytest.mark.parametrize("typ,values,dtype", [
    ("b", [[-128, 127]], np.int8), ("B", [[0, 255]], np.uint8),
    ("s", [[-32768, 32767]], np.int16), ("S", [[65535, 1]], np.uint16),
    ("l", [[-2**31, 7]], np.int32), ("L", [[2**32 - 1, 0]], np.uint32),
    ("j", [[-2**63, 5]], np.int64), ("J", [[2**64 - 1, 3]], np.uint64),
    ("f", [[1.5, -2.25]], np.float32), ("d", [[np.pi, -1e300]], np.float64),
])
def test_numeric_types_round_trip(typ, values, dtype):
    (klv,) = gpmf.parse(gpmf.encode_numeric("TEST", typ, np.array(values, dtype=dtype)))
    out = gpmf.decode_numeric(klv)
    assert out.dtype == dtype and out.tolist() == values
    assert klv.struct_size == 2 * np.dtype(dtype).itemsize and klv.repeat == 1


def test_fixed_point_types():
    q = klv_header("FIXQ", "q", 4, 2) + b"\x00\x01\x80\x00" + b"\xff\xff\x40\x00"  # 1.5, -0.75
    big_q = klv_header("FIXQ", "Q", 8, 1) + b"\x00\x00\x00\x02\x40\x00\x00\x00"  # 2.25
    assert gpmf.decode_numeric(gpmf.parse(q)[0]).ravel().tolist() == [1.5, -0.75]
    assert gpmf.decode_numeric(gpmf.parse(big_q)[0]).ravel().tolist() == [2.25]
    assert gpmf.parse(gpmf.encode_numeric("FIXQ", "q", [1.5, -0.75]))[0].data == q[8:]


def test_text_fourcc_date_guid():
    units = gpmf.parse(klv_header("UNIT", "c", 3, 3) + b"degm\x00\x00m/s" + b"\x00\x00\x00")[0]
    assert gpmf.decode_strings(units) == ("deg", "m", "m/s")
    siun = gpmf.parse(klv_header("SIUN", "c", 4, 1) + b"m/s\xb2")[0]  # 0xB2 is '²' (Latin-1)
    assert gpmf.decode_strings(siun) == ("m/s²",)
    utf8 = gpmf.parse(gpmf.encode_string("RMRK", "µT ✓", "u"))[0]
    assert utf8.type == "u" and gpmf.decode_strings(utf8) == ("µT ✓",)
    fourcc = gpmf.parse(klv_header("SCEN", "F", 4, 2) + b"SNOWURBA")[0]
    assert gpmf.decode_strings(fourcc) == ("SNOW", "URBA")
    date = gpmf.parse(klv_header("GPSU", "U", 16, 1) + b"170417173103.000")[0]
    assert gpmf.decode_strings(date) == ("170417173103.000",)
    guid = gpmf.parse(klv_header("CPID", "G", 16, 1) + bytes(range(16)))[0]
    assert gpmf.decode_strings(guid) == (bytes(range(16)).hex(),)
    bad = gpmf.parse(klv_header("RMRK", "u", 1, 2) + b"\xff\xfe\x00\x00")[0]
    with pytest.raises(GPMFError, match="not valid UTF-8"):
        gpmf.decode_strings(bad)


def test_complex_type_with_arrays():
    assert gpmf.expand_type("f[3]L") == "fffL"
    assert gpmf.expand_type("JlllSSSSBB") == "JlllSSSSBB"
    recs = np.array([(1.0, 2.0, 3.0, 7), (4.0, 5.0, 6.0, 8)], dtype=gpmf.complex_dtype("fffL"))
    data = gpmf.encode_complex("myDD", "f[3]L", recs)
    assert data[:8] == klv_header("myDD", "?", 16, 2)
    out = gpmf.decode_complex(gpmf.parse(data)[0], "f[3]L")
    assert out["f0"].tolist() == [1.0, 4.0] and out["f3"].tolist() == [7, 8]
    with pytest.raises(GPMFError, match="struct size 16 != 10 bytes"):
        gpmf.decode_complex(gpmf.parse(data)[0], "fsL")
    for bad in ("[3]f", "fx", "f[70]", "f[99999999999999]", "f" * 65):
        with pytest.raises(GPMFError, match="TYPE"):
            gpmf.expand_type(bad)


# ---- the real raw payloads -------------------------------------------------------------


def _streams(klvs):
    """{fourcc: (repeat, struct size, type)} of each STRM's first data KLV, per device name."""
    out = {}
    for devc in klvs:
        name = gpmf.decode_strings(devc.find("DVNM"))[0]
        for strm in devc.children:
            for k in strm.children:
                if strm.key == "STRM" and k.key not in ("STMP", "TSMP", "STNM", "SIUN", "UNIT",
                                                        "SCAL", "TYPE", "TICK", "TMPC", "EMPT",
                                                        "MTRX", "ORIN", "ORIO", "GPSU", "GPSF",
                                                        "GPSP"):
                    out.setdefault((name, k.key), (k.repeat, k.struct_size, k.type))
    return out


def test_raw_payloads_reencode_byte_exact(raw_payloads):
    for name, raw in raw_payloads.items():
        klvs = gpmf.parse(raw, source=f"{name}.raw")
        assert b"".join(gpmf.encode(k) for k in klvs) == raw, name


def test_hero5_raw_facts(raw_payloads):
    (devc,) = gpmf.parse(raw_payloads["hero5"])
    assert gpmf.decode_strings(devc.find("DVNM")) == ("Camera",)
    s = _streams([devc])
    assert s[("Camera", "ACCL")] == (199, 6, "s") and s[("Camera", "GYRO")] == (399, 6, "s")
    assert s[("Camera", "GPS5")] == (18, 20, "l")
    assert s[("Camera", "ISOG")][0] == s[("Camera", "SHUT")][0] == 24
    gps = [c for c in devc.children if c.find("GPS5")][0]
    assert gpmf.decode_strings(gps.find("GPSU")) == ("170417173103.000",)
    assert gpmf.decode_strings(gps.find("UNIT")) == ("deg", "deg", "m", "m/s", "m/s")
    assert gpmf.decode_numeric(gps.find("SCAL")).ravel().tolist() == [1e7, 1e7, 1000, 1000, 100]
    accl = [c for c in devc.children if c.find("ACCL")][0]
    assert gpmf.decode_strings(accl.find("STNM")) == (
        "Accelerometer (up/down, right/left, forward/back)",)
    assert gpmf.decode_numeric(accl.find("ACCL"))[0].tolist() == [4084, -76, 387]  # hand-read


def test_hero6_and_ble_raw_facts(raw_payloads):
    (devc,) = gpmf.parse(raw_payloads["hero6"])
    s = _streams([devc])
    assert gpmf.decode_strings(devc.find("DVNM")) == ("Hero6 Black",)
    assert s[("Hero6 Black", "ACCL")][0] == s[("Hero6 Black", "GYRO")][0] == 204
    assert s[("Hero6 Black", "WRGB")] == (30, 12, "f")
    face = [c for c in devc.children if c.find("FACE")][0]
    assert gpmf.decode_strings(face.find("TYPE")) == ("Lffff",)
    assert sum(k.key == "FACE" for k in face.children) == 15  # one FACE KLV per frame
    camera, ble = gpmf.parse(raw_payloads["hero6+ble"])
    assert [gpmf.decode_strings(d.find("DVNM"))[0] for d in (camera, ble)] == [
        "Hero6 Black", "SENSORB6"]
    assert gpmf.decode_numeric(ble.find("DVID")).item() == 16778241
    accl = [c for c in camera.children if c.find("ACCL")][0]
    assert gpmf.decode_strings(accl.find("ORIN")) == ("YxZ",)
    assert gpmf.decode_strings(accl.find("ORIO")) == ("ZXY",)
    assert _streams([ble])[("SENSORB6", "acc1")] == (82, 16, "b")


def test_karma_and_fusion_raw_facts(raw_payloads):
    camera, karma = gpmf.parse(raw_payloads["karma"])
    assert gpmf.decode_strings(karma.find("DVNM")) == ("GoPro Karma v1.0",)
    s = _streams([camera, karma])
    assert s[("Camera", "ACCL")][0] == 196 and s[("Camera", "GYRO")][0] == 392
    assert [k for (dev, k) in s if dev == "GoPro Karma v1.0"] == [
        "FWVS", "KBAT", "GPRI", "ATTD", "GLPI", "VFRH", "SYST", "BPOS", "ATTR", "SIMU",
        "ESCS", "SCPR", "LNED", "CYTS", "CSEN"]
    gpri = [c for c in karma.children if c.find("GPRI")][0]
    assert gpmf.decode_strings(gpri.find("TYPE")) == ("JlllSSSSBB",)
    assert s[("GoPro Karma v1.0", "GPRI")] == (4, 30, "?")
    (fusion,) = gpmf.parse(raw_payloads["Fusion"])
    s = _streams([fusion])
    assert s[("Fusion", "GYRO")] == (3300, 6, "s") and s[("Fusion", "ACCL")] == (197, 12, "f")
    assert s[("Fusion", "MAGN")][0] == 25 and s[("Fusion", "GPS5")][0] == 19
    stmp = [gpmf.decode_numeric(c.find("STMP")).item() for c in fusion.children
            if c.key == "STRM" and c.find("STMP")]
    assert stmp == [81978859, 82006526, 81975439]  # ACCL, GYRO, SHUT (µs)


def test_raw_payload_values_match_reference(raw_payloads, ref_raw_values):
    for name, raw in raw_payloads.items():
        series = decode_payloads([Payload(0.0, 1.0, raw)], source=name)
        assert {"ACCL", "GYRO", "SHUT"} <= set(series), name
        for fourcc, s in series.items():
            ref = ref_raw_values(raw, fourcc)
            assert ref.shape == s.values.shape, (name, fourcc)
            np.testing.assert_allclose(s.values, ref, rtol=0, atol=1e-9, err_msg=f"{name} {fourcc}")


# ---- hostile input -------------------------------------------------------------------------


def test_every_truncation_errors_or_parses_a_prefix(raw_payloads):
    for name in ("karma", "hero6+ble"):  # two DEVCs each: one cut is a valid payload
        raw = raw_payloads[name]
        full = gpmf.parse(raw)
        valid = []
        for n in range(len(raw)):
            try:
                got = gpmf.parse(raw[:n], source=f"{name}.raw")
            except GPMFError as err:
                assert f"{name}.raw: byte " in str(err)
                continue
            assert got == full[:len(got)]
            valid.append(n)
        assert valid == [0, len(gpmf.encode(full[0]))], name


def test_overflowing_struct_size_times_repeat():
    data = klv_header("ACCL", "s", 6, 400) + bytes(12)
    msg = (r"x\.raw: byte 0: KLV 'ACCL' struct size 6 x repeat 400 = 2400 bytes overruns "
           r"the buffer, which ends at byte 20")
    with pytest.raises(GPMFError, match=msg):
        gpmf.parse(data, source="x.raw")
    nested = gpmf.encode_nest("STRM", [klv_header("GYRO", "s", 6, 2) + bytes(12)])
    inner_lie = nested[:8] + klv_header("GYRO", "s", 6, 3) + nested[16:]
    with pytest.raises(GPMFError, match="byte 8: KLV 'GYRO'.*overruns STRM at byte 0"):
        gpmf.parse(inner_lie)


def test_zero_sizes():
    with pytest.raises(GPMFError, match="struct size 0 with repeat 5"):
        gpmf.parse(klv_header("ACCL", "s", 0, 5))
    (empty,) = gpmf.parse(klv_header("FACE", "?", 20, 0))  # legal: an empty sample keeps timing
    assert empty.repeat == 0 and empty.data == b""
    (devc,) = gpmf.parse(klv_header("DEVC", "\0", 1, 0) + bytes(8))  # empty nest, zero fill
    assert devc.children == ()
    assert gpmf.parse(bytes(64)) == ()  # all GPMF_KEY_END filler


def test_bad_keys_types_and_sizes():
    with pytest.raises(GPMFError, match=r"byte 0: invalid FourCC b'\\x00\\x01AB'"):
        gpmf.parse(b"\x00\x01ABs\x02\x00\x01\x00\x01\x00\x00")
    with pytest.raises(GPMFError, match="unknown type char 'x'"):
        gpmf.parse(klv_header("ACCL", "x", 2, 1) + bytes(4))
    with pytest.raises(GPMFError, match="struct size 3 is not a multiple of the 2-byte type 's'"):
        gpmf.parse(klv_header("ACCL", "s", 3, 1) + bytes(4))
    with pytest.raises(GPMFError, match="3 trailing bytes"):
        gpmf.parse(gpmf.encode_numeric("DVID", "L", 1) + b"abc")
    with pytest.raises(GPMFError, match="cannot encode 'ACCL'"):
        gpmf.encode_numeric("ACCL", "s", [40000])


def test_nesting_depth_limit():
    def nest(depth: int) -> bytes:
        body = gpmf.encode_numeric("LEAF", "L", 1)
        for _ in range(depth):
            body = gpmf.encode_nest("NEST", [body])
        return body

    klvs = gpmf.parse(nest(gpmf.MAX_DEPTH - 1))  # 15 nests + the leaf = 16 levels
    assert max(d for d, _ in gpmf.walk(klvs)) == gpmf.MAX_DEPTH - 1
    with pytest.raises(GPMFError, match="nests deeper than 16 levels"):
        gpmf.parse(nest(gpmf.MAX_DEPTH), source="deep")


def test_random_bytes_raise_gpmf_error():
    rng = np.random.default_rng(1234)
    for _ in range(500):
        data = rng.integers(0, 256, rng.integers(1, 400), dtype=np.uint8).tobytes()
        with pytest.raises(GPMFError):
            decode_payloads([Payload(0.0, 1.0, data)], source="random")


@pytest.mark.slow
def test_fuzzed_payloads_only_raise_gpmf_error(raw_payloads):
    rng = np.random.default_rng(7)
    seeds = [bytearray(raw_payloads[n]) for n in ("karma", "hero6", "hero6+ble", "Fusion")]
    start, outcomes = time.perf_counter(), {"ok": 0, "error": 0}
    for i in range(3000):
        data = bytearray(seeds[i % len(seeds)])
        for _ in range(rng.integers(1, 4)):
            pos = int(rng.integers(0, len(data)))
            op = rng.integers(0, 3)
            if op == 0:
                data[pos] = int(rng.integers(0, 256))  # flip a byte
            elif op == 1:
                del data[pos:pos + int(rng.integers(1, 9))]  # drop bytes
            else:
                data[pos:pos] = rng.integers(0, 256, 4, dtype=np.uint8).tobytes()  # insert a word
        try:
            decode_payloads([Payload(0.0, 1.0, bytes(data)),
                             Payload(1.0, 1.0, raw_payloads["karma"])], source="fuzz")
            outcomes["ok"] += 1
        except GPMFError:
            outcomes["error"] += 1
    assert outcomes["ok"] > 100 and outcomes["error"] > 1000  # both paths exercised
    # A hang guard, not a timing: 3,000 bounded parses take about 5 s even on a loaded 2-core box.
    assert time.perf_counter() - start < 120


def test_klv_record_helpers():
    klv = KLV("STRM", gpmf.NEST, 1, 0, children=(KLV("TSMP", "L", 4, 1, b"\0\0\0\1"),))
    assert klv.nested and klv.find("TSMP").data == b"\0\0\0\1" and klv.find("ACCL") is None
