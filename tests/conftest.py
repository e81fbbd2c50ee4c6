"""Fixtures for every test: the real GoPro sample files and GoPro's reference parser."""

from __future__ import annotations

from pathlib import Path

import pytest

# Real GoPro files travel with the tests (MIT, see its README.md), so every clone tests against them.
GOPRO_DIR = Path(__file__).resolve().parent / "fixtures" / "gopro"


@pytest.fixture(scope="session")
def gopro_dir() -> Path:
    assert (GOPRO_DIR / "karma.mp4").is_file(), f"GoPro sample files missing from {GOPRO_DIR}"
    return GOPRO_DIR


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
def synth_catalog(tmp_path_factory) -> Path:
    """A small real catalog: 4 synthetic play recordings (4 s at 10 fps, 4 envs), ingested at 96 px."""
    from playful.ingest import IngestConfig, ingest
    from playful.synth import SynthConfig, synth

    tmp = tmp_path_factory.mktemp("synth_catalog")
    synth(SynthConfig(out=tmp / "videos", recordings=4, seconds=4, fps=10, env=("kitchen", "office", "lab", "garage")))
    ingest(IngestConfig(videos=tmp / "videos", out=tmp / "catalog", fps=10, size=96, workers=1))
    return tmp / "catalog"


@pytest.fixture(scope="session")
def play_shards(synth_catalog, tmp_path_factory) -> Path:
    """4 recordings x 40 frames at 96 px: 3 in train over several shards, 1 in val."""
    from tests.helpers import build_shards

    return build_shards(synth_catalog, tmp_path_factory.mktemp("train_shards") / "shards", val=0.25)
