"""The catalog format: RecordingRow at its edges, version 2 as written, version 1 catalogs as read."""

from __future__ import annotations

import json
import re
from dataclasses import fields, replace

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from playful.ingest import IngestConfig, ingest
from playful.ingest import catalog as cat
from playful.synth import SynthConfig, synth
from tests.helpers import v1_catalog

V1_NAMES = {"GX010001": "kitchen", "GX010002": "office", "GX010009": "kitchen"}  # the fixture's README


def row(**changes) -> cat.RecordingRow:
    base = cat.RecordingRow(id="0123456789abcdef", name="GX010001", source_files=("/v/GX010001.MP4",),
                            env="kitchen", task="play", status="ok", settings='{"fingerprint": "f"}',
                            software_version="0.1.0", duration=2.0, frames_kept=10, poses_valid=9)
    return replace(base, **changes)


def test_the_row_has_the_schema_columns_and_round_trips_at_both_edges(tmp_path):
    names = [f.name for f in fields(cat.RecordingRow)]
    assert sorted(set(names) - {"warnings"}) == sorted(cat.RECORDING_SCHEMA.names)
    warned = row(warnings=("few poses",))
    assert warned.to_dict()["warnings"] == ["few poses"] and "warnings" not in row().to_dict()
    assert cat.RecordingRow.from_dict(json.loads(json.dumps(warned.to_dict()))) == warned
    cat.write_state(tmp_path, warned)
    assert cat.read_state_rows(tmp_path) == [warned]
    failed = row(id="fedcba9876543210", name="GX010000", status="error", error="/v/GX010000.MP4: broken",
                 frames_kept=None, poses_valid=None)
    cat.write_recordings(tmp_path, [warned, failed])
    # Parquet keeps the columns only, in the catalog's order (env, name, id)
    assert cat.read_recordings(tmp_path) == [failed, replace(warned, warnings=())]


def test_a_row_without_its_identity_is_refused_naming_the_file(tmp_path):
    with pytest.raises(ValueError, match="needs id, settings"):
        cat.RecordingRow.from_dict({k: v for k, v in row().to_dict().items() if k not in ("id", "settings")})
    path = cat.state_path(tmp_path, "bad")
    path.parent.mkdir()
    path.write_text("[]")
    with pytest.raises(ValueError, match=re.escape(f"{path}: a recording row must be an object")):
        cat.read_state_rows(tmp_path)


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    folder = tmp_path_factory.mktemp("videos")
    synth(SynthConfig(out=folder, recordings=1, seconds=1.0, fps=10, env=("lab",), seed=3, workers=1))
    return folder


def test_ingest_writes_version_2_with_every_frame_column(video, tmp_path):
    summary = ingest(IngestConfig(videos=video, out=tmp_path, fps=5, size=32, workers=1))
    (written,) = summary.rows
    assert isinstance(written, cat.RecordingRow) and written.ok and summary.frames == written.frames_kept == 5
    assert json.loads((tmp_path / cat.CATALOG_JSON).read_text())["format_version"] == cat.FORMAT_VERSION == 2
    assert json.loads(written.settings)["format_version"] == 2  # in the fingerprint: no v1 row is ever done
    assert pq.read_schema(cat.frames_path(tmp_path, written.id)).names == cat.FRAME_SCHEMA.names
    assert cat.read_recordings(tmp_path) == [written] == cat.read_state_rows(tmp_path)


def test_the_v1_fixture_reads_with_its_values(tmp_path):
    catalog = v1_catalog(tmp_path)
    assert cat.read_catalog_json(catalog)["format_version"] == 1
    rows = {r.name: r for r in cat.read_recordings(catalog)}
    assert {n: r.env for n, r in rows.items()} == V1_NAMES
    assert cat.read_state_rows(catalog) == sorted(rows.values(), key=lambda r: r.id)
    early, late, bad = rows["GX010001"], rows["GX010002"], rows["GX010009"]
    assert (early.pose_source, late.pose_source) == ("sidecar:tum", "vo+imu")
    assert early.frames_kept == late.frames_kept == early.poses_valid == late.poses_valid == 10
    assert (early.width, early.height, early.duration, early.telemetry) == (320, 240, 2.0, True)
    assert not bad.ok and "not a readable video file" in bad.error and bad.frames_kept is bad.duration is None
    assert not cat.frames_path(catalog, bad.id).exists()
    # the early writer's frames file lacks the two columns; they read as null
    assert not set(cat.OPTIONAL_IN_V1) & set(pq.read_schema(cat.frames_path(catalog, early.id)).names)
    frames = cat.read_frames(catalog, early.id).to_pydict()
    assert list(frames) == cat.FRAME_SCHEMA.names
    assert frames["pose_segment"] == frames["pose_quality"] == [None] * 10
    assert frames["frame_index"] == list(range(10)) and np.allclose(frames["time"], np.arange(10) / 5)
    assert frames["pose_valid"] == [True] * 10 and frames["action_valid"] == [True] * 9 + [False]
    assert frames["pose"][0] == [3.0197587466, 1.3477953725, 1.4288961622, -0.5553564741847986, -0.625930966295773,
                                 0.416550375080849, 0.35535249687187115]  # the sidecar's first pose, as written
    image = cv2.imdecode(np.frombuffer(frames["jpeg"][0], np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (32, 43, 3) and (frames["width"][0], frames["height"][0]) == (43, 32)
    # the last v1 writer's: read as written
    late_frames = cat.read_frames(catalog, late.id, columns=["pose", "pose_segment", "pose_quality"])
    assert late_frames.column_names == ["pose", "pose_segment", "pose_quality"]
    assert late_frames.column("pose").to_pylist()[0] == [0, 0, 0, 0, 0, 0, 1]  # VO: the first camera is the world
    assert late_frames.column("pose_segment").to_pylist() == [0] * 10
    quality = late_frames.column("pose_quality").to_pylist()
    assert quality[0] == 0.0 and all(0 < q <= 1 for q in quality[1:])  # 0: the map's first frame


def test_other_catalog_versions_are_refused_naming_the_file(tmp_path):
    catalog = v1_catalog(tmp_path)
    meta = json.loads((catalog / cat.CATALOG_JSON).read_text())
    (catalog / cat.CATALOG_JSON).write_text(json.dumps(meta | {"format_version": 3}))
    with pytest.raises(ValueError, match=re.escape(f"{catalog / cat.CATALOG_JSON}: format 'playful-catalog' "
                                                   "version 3; this playful reads 'playful-catalog' versions 1, 2")):
        cat.read_recordings(catalog)


def test_ingest_into_a_v1_catalog_is_refused_until_overwrite_rebuilds_it(video, tmp_path):
    catalog = v1_catalog(tmp_path)
    before = {str(p): p.read_bytes() for p in sorted(catalog.rglob("*")) if p.is_file() and p.name != "catalog.lock"}
    config = IngestConfig(videos=video, out=catalog, fps=5, size=32, workers=1)
    with pytest.raises(ValueError, match=re.escape(
            f"catalog {catalog} is format version 1 (play shard and play inspect read it as it is); this playful "
            "writes version 2: pass --overwrite to re-ingest it as version 2, or choose another --out")):
        ingest(config)
    assert {str(p): p.read_bytes() for p in sorted(catalog.rglob("*"))
            if p.is_file() and p.name != "catalog.lock"} == before
    summary = ingest(replace(config, overwrite=True))
    assert summary.ok == 1 and cat.read_catalog_json(catalog)["format_version"] == 2
    assert cat.read_recordings(catalog) == list(summary.rows)  # the version 1 rows are gone with their frames
    assert sorted(p.stem for p in (catalog / cat.FRAMES_DIR).iterdir()) == [summary.rows[0].id]
