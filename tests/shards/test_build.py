"""``shard()``: deterministic bytes, atomic replacement, option checks, catalog errors, manifest and card."""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from playful.ingest import catalog as cat
from playful.shards import format as fmt
from playful.shards.build import shard
from playful.shards.card import FIELD_DOCS, recipe_code
from playful.shards.config import ShardConfig
from playful.shards.manifest import SplitSummary
from tests.helpers import v1_catalog


@pytest.fixture(scope="module")
def catalog(synth_catalog) -> Path:
    """The shared 4-recording synthetic catalog (tests/conftest.py); tests copy it before damaging it."""
    return synth_catalog


@pytest.fixture(scope="module")
def built(catalog, tmp_path_factory) -> tuple[ShardConfig, dict]:
    config = ShardConfig(catalog=catalog, out=tmp_path_factory.mktemp("built") / "shards", val=0.25,
                         license="CC-BY-4.0")
    shard(config)
    return config, json.loads((config.out / fmt.MANIFEST_FILE).read_text())


def contents(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_same_catalog_and_options_give_byte_identical_sets(catalog, tmp_path):
    config = ShardConfig(catalog=catalog, out=tmp_path / "shards")
    shard(config)
    first = contents(config.out)
    config.out.rename(tmp_path / "first")
    summary = shard(config)
    assert not summary.up_to_date and contents(config.out) == first
    assert {"train-000000.tar", "val-000000.tar", fmt.INDEX_FILE, fmt.MANIFEST_FILE, fmt.CARD_FILE,
            "train.wids.json", "val.wids.json"} <= set(first)


def test_rerun_is_up_to_date_other_options_refused_overwrite_replaces(catalog, tmp_path):
    config = ShardConfig(catalog=catalog, out=tmp_path / "shards")
    shard(config)
    assert shard(config).up_to_date
    with pytest.raises(ValueError, match=r"offset \(there 3, now 2\)"):
        shard(ShardConfig(catalog=catalog, out=config.out, offset=2))
    summary = shard(ShardConfig(catalog=catalog, out=config.out, offset=2, overwrite=True))
    assert not summary.up_to_date
    assert json.loads((config.out / fmt.MANIFEST_FILE).read_text())["options"]["offset"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shards"]


def test_refuses_a_folder_that_is_not_a_shard_set(catalog, tmp_path):
    (tmp_path / "shards").mkdir()
    (tmp_path / "shards" / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="no readable manifest.json"):
        shard(ShardConfig(catalog=catalog, out=tmp_path / "shards"))
    assert (tmp_path / "shards" / "notes.txt").exists()


def test_a_failure_midway_leaves_the_previous_set_and_no_temporary_folder(catalog, tmp_path):
    config = ShardConfig(catalog=catalog, out=tmp_path / "shards")
    shard(config)
    before = contents(config.out)

    def boom(info):
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        shard(ShardConfig(catalog=catalog, out=config.out, seed=1, overwrite=True), on_shard=boom)
    assert contents(config.out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shards"]


def broken_copy(catalog: Path, tmp_path: Path) -> tuple[Path, str]:
    copy = tmp_path / "catalog"
    shutil.copytree(catalog, copy)
    return copy, cat.read_recordings(copy)[0].id


@pytest.mark.parametrize("damage", ["no recordings", "no frames file", "garbage frames file", "rows mismatch"])
def test_catalog_problems_name_the_file(catalog, tmp_path, damage):
    copy, rec_id = broken_copy(catalog, tmp_path)
    frames = cat.frames_path(copy, rec_id)
    if damage == "no recordings":
        (copy / cat.RECORDINGS_FILE).unlink()
        bad = copy / cat.RECORDINGS_FILE
    elif damage == "no frames file":
        frames.unlink()
        bad = frames
    elif damage == "garbage frames file":
        frames.write_bytes(b"not parquet at all")
        bad = frames
    else:
        table = pq.read_table(frames)
        pq.write_table(table.slice(0, table.num_rows - 1), frames)
        bad = frames
    out = tmp_path / "shards"
    with pytest.raises(ValueError, match=re.escape(str(bad))):
        shard(ShardConfig(catalog=copy, out=out, val=0.0))
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["catalog"]


def test_manifest_counts_stats_and_fingerprint(built):
    config, manifest = built
    assert (manifest["format"], manifest["format_version"]) == (fmt.FORMAT, fmt.FORMAT_VERSION)
    assert manifest["options"] == {k: v for k, v in config.to_json_dict().items() if k != "overwrite"}
    assert len(manifest["catalog"]["fingerprint"]) == 64
    index = pq.read_table(config.out / fmt.INDEX_FILE)
    # Parquet names a list's child "element" where Arrow says "item": compare all else
    assert [(f.name, f.nullable) for f in index.schema] == [(f.name, f.nullable) for f in fmt.INDEX_SCHEMA]
    assert index.schema.metadata == fmt.INDEX_SCHEMA.metadata and index.cast(fmt.INDEX_SCHEMA)
    rows = index.to_pylist()
    train = np.array([r["action"] for r in rows if r["split"] == "train" and r["action_valid"]
                      and not r["is_context"]])
    np.testing.assert_allclose(manifest["action_mean"], train.mean(0), rtol=1e-12)
    np.testing.assert_allclose(manifest["action_std"], train.std(0), rtol=1e-9)
    assert manifest["action_count"] == len(train)
    for split, totals in manifest["splits"].items():
        shards = [s for s in manifest["shards"] if s["split"] == split]
        assert totals["samples"] == sum(not r["is_context"] for r in rows if r["split"] == split)
        assert totals["bytes"] == sum(s["bytes"] for s in shards)
        wids = json.loads((config.out / fmt.WIDS_PATTERN.format(split=split)).read_text())
        assert wids["__kind__"] == "wids-shard-index-v1" and wids["wids_version"] == 1
        assert [(e["url"], e["nsamples"]) for e in wids["shardlist"]] == [
            (s["name"], s["samples"] + s["context_samples"]) for s in shards]


def test_fingerprint_follows_the_catalog_contents(catalog, tmp_path):
    from playful.shards.manifest import catalog_fingerprint

    copy, rec_id = broken_copy(catalog, tmp_path)
    rows = cat.read_recordings(copy)
    moved = tmp_path / "moved"
    copy.rename(moved)
    assert catalog_fingerprint(moved, rows) == catalog_fingerprint(catalog, rows)
    with open(cat.frames_path(moved, rec_id), "ab") as f:
        f.write(b"\0")
    assert catalog_fingerprint(moved, rows) != catalog_fingerprint(catalog, rows)


def test_card_recipe_runs_against_the_shards(built, monkeypatch):
    config, manifest = built
    card = (config.out / fmt.CARD_FILE).read_text()
    assert card.startswith("---\nlicense: CC-BY-4.0\n") and set(FIELD_DOCS) == set(fmt.SAMPLE_FIELDS)
    for needle in ("qx qy qz qw", "inv(T_wc[t]) @ T_wc[t+1]", "x right, y down, z forward",
                   "Playful Interactions for Representation Learning", manifest["catalog"]["fingerprint"][:16]):
        assert needle in card
    monkeypatch.chdir(config.out)
    scope: dict = {}
    exec(compile(recipe_code(card), str(config.out / fmt.CARD_FILE), "exec"), scope)
    assert len(scope["pairs"]) == manifest["splits"]["train"]["pairs"] > 0
    assert len(scope["bc"]) == manifest["action_count"]
    assert all(a[:2] == b[:2] == b"\xff\xd8" for a, b in scope["pairs"])


def test_stale_temporary_folders_of_dead_runs_are_removed(catalog, tmp_path):
    stale = tmp_path / "shards.partial-999999999"
    stale.mkdir()
    (stale / "train-000000.tar").write_bytes(b"half")
    mine = tmp_path / f"shards.partial-{os.getppid()}"  # a live process: left alone
    mine.mkdir()
    shard(ShardConfig(catalog=catalog, out=tmp_path / "shards"))
    assert not stale.exists() and mine.exists()


def test_a_manifest_of_the_wrong_shape_is_named(catalog, tmp_path):
    out = tmp_path / "shards"
    out.mkdir()
    (out / fmt.MANIFEST_FILE).write_text("[]")
    with pytest.raises(ValueError, match="no readable manifest.json"):
        shard(ShardConfig(catalog=catalog, out=out))
    with pytest.raises(ValueError, match="is not a playful shard set .*no readable manifest.json"):
        shard(ShardConfig(catalog=catalog, out=out, overwrite=True))
    assert (out / fmt.MANIFEST_FILE).read_text() == "[]"


def _sample_metas(out: Path) -> dict[str, dict]:
    import tarfile

    metas = {}
    for tar in sorted(out.glob("*.tar")):
        with tarfile.open(tar) as tf:
            for m in tf.getmembers():
                if m.name.endswith(".json"):
                    meta = json.loads(tf.extractfile(m).read())
                    if not meta["is_context"]:
                        metas[meta["key"]] = meta
    return metas


def test_samples_carry_the_pose_segment_and_older_catalogs_give_null(catalog, tmp_path):
    # a VO catalog re-initialised at frame 20 of one recording (written into a copy of the sidecar one)
    copy, rec_id = broken_copy(catalog, tmp_path)
    path = cat.frames_path(copy, rec_id)
    table = pq.read_table(path)
    segment = [0 if i < 20 else 1 for i in range(table.num_rows)]
    i = table.schema.get_field_index("pose_segment")
    pq.write_table(table.set_column(i, table.schema.field(i), pa.array(segment, pa.int32())), path)
    shard(ShardConfig(catalog=copy, out=tmp_path / "vo"))
    metas = _sample_metas(tmp_path / "vo")
    ours = sorted((m["frame_index"], m["pose_segment"]) for m in metas.values() if m["recording"] == rec_id)
    assert ours == [(t, 0 if t < 20 else 1) for t, _ in ours] and len(ours) == table.num_rows
    assert {m["pose_segment"] for m in metas.values() if m["recording"] != rec_id} == {None}  # sidecar poses
    # a catalog without a pose_segment column: the samples say null
    pq.write_table(table.drop_columns(["pose_segment"]), path)
    shard(ShardConfig(catalog=copy, out=tmp_path / "old"))
    assert {m["pose_segment"] for m in _sample_metas(tmp_path / "old").values()} == {None}


# --- --overwrite replaces only a shard set --------------------------------------------------------


def tree(folder: Path) -> dict[str, bytes | None]:
    """Every path under ``folder`` with its bytes (None for a folder): what a refusal must leave as it was."""
    return {str(p.relative_to(folder)): None if p.is_dir() else p.read_bytes() for p in sorted(folder.rglob("*"))}


def test_overwrite_refuses_the_catalog_it_reads(catalog, tmp_path):
    copy, _ = broken_copy(catalog, tmp_path)
    before = tree(tmp_path)
    for overwrite in (True, False):
        with pytest.raises(ValueError, match=rf"--out {re.escape(str(copy))} is the catalog it reads"):
            shard(ShardConfig(catalog=copy, out=copy, overwrite=overwrite))
    assert tree(tmp_path) == before


def test_overwrite_refuses_a_folder_that_holds_the_catalog(catalog, tmp_path):
    copy, _ = broken_copy(catalog, tmp_path)
    (tmp_path / "notes.txt").write_text("mine")
    before = tree(tmp_path)
    with pytest.raises(ValueError, match=rf"--out {re.escape(str(tmp_path))} holds \(catalog\) the catalog it reads"):
        shard(ShardConfig(catalog=copy, out=tmp_path, overwrite=True))
    assert tree(tmp_path) == before


def test_out_dot_is_refused_with_a_message(catalog, tmp_path, monkeypatch):
    work = tmp_path / "work"
    work.mkdir()
    (work / "notes.txt").write_text("mine")
    monkeypatch.chdir(work)
    for overwrite in (True, False):
        with pytest.raises(ValueError, match=rf"--out \. is the current folder \({re.escape(str(work))}\)"):
            shard(ShardConfig(catalog=catalog, out=Path("."), overwrite=overwrite))
    with pytest.raises(ValueError, match=r"--out \.\. is a folder above the current one"):
        shard(ShardConfig(catalog=catalog, out=Path(".."), overwrite=True))
    assert tree(tmp_path) == {"work": None, "work/notes.txt": b"mine"}


def test_overwrite_refuses_an_unrelated_folder_naming_what_is_in_it(catalog, tmp_path):
    out = tmp_path / "photos"
    out.mkdir()
    for i in range(7):
        (out / f"img{i}.jpg").write_bytes(b"jpeg")
    (out / "album").mkdir()
    before = tree(tmp_path)
    with pytest.raises(ValueError, match=rf"--out {re.escape(str(out))} is not a playful shard set "
                                         r"\(no manifest.json\); it holds album/, img0.jpg, img1.jpg, img2.jpg, "
                                         r"img3.jpg and 3 more\. playful replaces only a playful shard set or "
                                         r"an empty folder"):
        shard(ShardConfig(catalog=catalog, out=out, overwrite=True))
    foreign = tmp_path / "site"
    foreign.mkdir()
    (foreign / fmt.MANIFEST_FILE).write_text(json.dumps({"name": "my web app"}))
    with pytest.raises(ValueError, match=r"is not a playful shard set \(manifest.json has format None"):
        shard(ShardConfig(catalog=catalog, out=foreign, overwrite=True))
    assert tree(tmp_path) == {**before, "site": None, "site/manifest.json": b'{"name": "my web app"}'}


def test_a_shard_set_holding_other_files_is_not_replaced(catalog, tmp_path):
    config = ShardConfig(catalog=catalog, out=tmp_path / "shards")
    shard(config)
    (config.out / "notes.txt").write_text("mine")
    before = tree(tmp_path)
    for other in (dict(offset=2, overwrite=True), dict(overwrite=True), {}):
        with pytest.raises(ValueError, match=r"holds a playful shard set and also notes\.txt, which playful did "
                                             r"not write there"):
            shard(ShardConfig(catalog=catalog, out=config.out, **other))
    assert tree(tmp_path) == before


def test_overwrite_replaces_a_shard_set_or_fills_an_empty_folder(catalog, tmp_path):
    config = ShardConfig(catalog=catalog, out=tmp_path / "shards")
    shard(config)
    replaced = shard(ShardConfig(catalog=catalog, out=config.out, seed=3, overwrite=True))
    assert not replaced.up_to_date
    assert json.loads((config.out / fmt.MANIFEST_FILE).read_text())["options"]["seed"] == 3
    (tmp_path / "empty").mkdir()
    assert shard(ShardConfig(catalog=catalog, out=tmp_path / "empty", overwrite=True)).shards
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "shards"]


def test_an_offset_that_leaves_no_pair_is_refused_naming_the_longest_recording(catalog, tmp_path):
    longest = max(r.frames_kept for r in cat.read_recordings(catalog))
    with pytest.raises(ValueError, match=rf"--offset {longest} leaves no .* longest recording has {longest} kept"):
        shard(ShardConfig(catalog=catalog, out=tmp_path / "shards", offset=longest))
    assert not (tmp_path / "shards").exists() and list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match=r"longest selected segment 8 \(--segment-frames 8\)"):
        shard(ShardConfig(catalog=catalog, out=tmp_path / "shards", offset=12, segment_frames=8, val=0, fraction=0.1))
    summary = shard(ShardConfig(catalog=catalog, out=tmp_path / "shards", offset=longest - 1))
    assert sum(s.pairs for s in summary.splits.values()) > 0


def test_the_summary_splits_are_the_manifest_s(built):
    config, manifest = built
    summary = shard(config)
    assert summary.up_to_date and all(isinstance(s, SplitSummary) for s in summary.splits.values())
    assert {name: s.to_dict() for name, s in summary.splits.items()} == manifest["splits"]


def test_play_shard_packs_a_v1_catalog(tmp_path):
    from typer.testing import CliRunner

    from playful.cli import app
    from playful.shards.verify import verify

    catalog, out = v1_catalog(tmp_path), tmp_path / "shards"
    result = CliRunner().invoke(app, ["shard", str(catalog), "--out", str(out), "--offset", "1", "--quiet"])
    assert result.exit_code == 0, result.output
    assert verify(out).ok
    manifest = json.loads((out / fmt.MANIFEST_FILE).read_text())
    assert manifest["catalog"]["settings"]["size"] == 32 and manifest["catalog"]["recordings"] == 3
    assert sorted(r["name"] for r in manifest["recordings"]) == ["GX010001", "GX010002"]  # not the error row
    assert sorted(manifest["splits"]) == ["train", "val"] and manifest["action_count"] == 9
    segments = {(m["recording_name"], m["frame_index"]): m["pose_segment"] for m in _sample_metas(out).values()}
    assert len(segments) == 20
    assert {s for (name, _), s in segments.items() if name == "GX010001"} == {None}  # written before segments
    assert {s for (name, _), s in segments.items() if name == "GX010002"} == {0}
