"""Fixtures for the GoPro telemetry tests: the real sample files and the reference parser."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

# ../shared/fixtures/gopro relative to the repository root
GOPRO_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "fixtures" / "gopro"
RAW_FILES = ("hero5", "hero6", "hero6+ble", "karma", "Fusion")


@pytest.fixture(scope="session")
def gopro_dir() -> Path:
    if not (GOPRO_DIR / "karma.mp4").is_file():
        pytest.skip(f"GoPro sample files not found in {GOPRO_DIR}")
    return GOPRO_DIR


@pytest.fixture(scope="session")
def raw_payloads(gopro_dir) -> dict[str, bytes]:
    return {name: (gopro_dir / f"{name}.raw").read_bytes() for name in RAW_FILES}


@pytest.fixture(scope="session")
def reference():
    """GoPro's C parser (py-gpmf-parser); tests that compare against it skip without it."""
    return pytest.importorskip("py_gpmf_parser")


@pytest.fixture(scope="session")
def ref_extract(reference):
    """``ref_extract(path, fourcc) -> (values, times)`` via GoProTelemetryExtractor."""
    from py_gpmf_parser.gopro_telemetry_extractor import GoProTelemetryExtractor

    cache: dict = {}

    def extract(path, fourcc):
        key = (str(path), fourcc)
        if key not in cache:
            ex = GoProTelemetryExtractor(str(path))
            ex.open_source()
            try:
                cache[key] = ex.extract_data(fourcc)
            finally:
                ex.close()
        return cache[key]

    return extract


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
