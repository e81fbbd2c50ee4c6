"""Fixtures for the GoPro telemetry tests: the raw sample payloads, the reference parser on buffers."""

from __future__ import annotations

import numpy as np
import pytest

RAW_FILES = ("hero5", "hero6", "hero6+ble", "karma", "Fusion")


@pytest.fixture(scope="session")
def raw_payloads(gopro_dir) -> dict[str, bytes]:
    return {name: (gopro_dir / f"{name}.raw").read_bytes() for name in RAW_FILES}


@pytest.fixture(scope="session")
def ref_raw_values(reference):
    """``ref_raw_values(buffer, fourcc)`` -> (N, k) scaled values (the extractor's loop)."""
    pg = reference
    levels = pg.GPMF_LEVELS.GPMF_RECURSE_LEVELS_AND_TOLERANT

    def values(raw: bytes, fourcc: str) -> np.ndarray:
        buf = np.frombuffer(raw, dtype="<u4").copy()  # the C parser reads native 32-bit words
        _, stream = pg.GPMF_Init(buf, len(raw))
        out = []
        while pg.GPMF_FindNext(stream, pg.Str2FourCC("STRM"), levels) == pg.GPMF_OK:
            if pg.GPMF_FindNext(stream, pg.Str2FourCC(fourcc), levels) != pg.GPMF_OK:
                continue
            k, n = pg.GPMF_ElementsInStruct(stream), pg.GPMF_Repeat(stream)
            if n:
                ret, data = pg.GPMF_ScaledData(stream, n * k * 8, 0, n, pg.GPMF_SampleType.DOUBLE)
                if ret == pg.GPMF_OK:
                    out.append(np.reshape(data[:n * k], (n, k)))
        return np.concatenate(out) if out else np.zeros((0, 0))

    return values
