"""The shard writer: self-contained pairs across cuts, exact sizes, deterministic JSON, real tars read back."""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import tarfile
from collections import Counter
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import webdataset as wds

from playful.ingest import catalog as cat
from playful.shards import format as fmt
from playful.shards import writer
from playful.shards.build import read_recordings, write_shard_set
from playful.shards.config import ShardConfig
from playful.shards.manifest import describe_catalog
from playful.shards.select import select_segments
from playful.shards.writer import encode_meta, tar_header, write_shards

SMALL = 60_000  # bytes: ~8 samples of the 96-px catalog per shard, so recordings cross many cuts


@pytest.fixture(scope="module")
def catalog(synth_catalog) -> Path:
    """The shared 4-recording synthetic catalog (tests/conftest.py); tests copy it before damaging it."""
    return synth_catalog


def build(catalog: Path, out: Path, shard_size: int = SMALL, **options) -> tuple[ShardConfig, dict]:
    config = ShardConfig(catalog=catalog, out=out, **options)
    out.mkdir(parents=True)
    rows = read_recordings(catalog)
    return config, write_shard_set(config, out, rows, describe_catalog(catalog, rows), shard_size=shard_size)


def read_shard(path: Path) -> list[dict]:
    """Samples of one tar with plain webdataset: key, jpg bytes, parsed json."""
    return [{"key": s["__key__"], "jpg": s["jpg"], "meta": json.loads(s["json"])}
            for s in wds.WebDataset(str(path), shardshuffle=False)]


def test_pairs_read_back_inside_each_shard_equal_the_index(catalog, tmp_path):
    out = tmp_path / "shards"
    _, manifest = build(catalog, out)
    formed, home = set(), Counter()
    for entry in manifest["shards"]:
        samples = read_shard(out / entry["name"])
        by_key = {s["key"]: s for s in samples}
        assert len(by_key) == len(samples), "keys unique within a shard"
        for s in samples:
            home[s["key"]] += not s["meta"]["is_context"]
            if s["meta"]["partner"] is not None:
                partner = by_key[s["meta"]["partner"]]  # inside this shard, or KeyError
                assert partner["meta"]["frame_index"] == s["meta"]["frame_index"] + 3
                formed.add((s["key"], partner["key"]))
    index = pq.read_table(out / fmt.INDEX_FILE).to_pylist()
    assert formed == {(r["key"], r["partner"]) for r in index if r["partner"] is not None}
    assert set(home.values()) == {1} and len(home) == sum(not r["is_context"] for r in index) == 160
    assert sum(s["context_samples"] for s in manifest["shards"]) > 0, "recordings were cut mid-way"


def test_cuts_respect_the_size_and_splits_never_share_a_shard(catalog, tmp_path):
    out = tmp_path / "shards"
    _, manifest = build(catalog, out)
    assert len(manifest["shards"]) > 10
    for entry in manifest["shards"]:
        path = out / entry["name"]
        assert path.stat().st_size == entry["bytes"] <= SMALL
        assert entry["name"].startswith(entry["split"] + "-")
        assert {s["meta"]["split"] for s in read_shard(path)} == {entry["split"]}
    names = [s["name"] for s in manifest["shards"] if s["split"] == "train"]
    assert names == [fmt.shard_name("train", i) for i in range(len(names))]


def test_context_samples_are_flagged_copies_at_the_end_and_never_anchors(catalog, tmp_path):
    out = tmp_path / "shards"
    _, manifest = build(catalog, out)
    for entry in manifest["shards"]:
        metas = [s["meta"] for s in read_shard(out / entry["name"])]
        flags = [m["is_context"] for m in metas]
        assert flags == sorted(flags), "context copies come last"
        assert sum(flags) == entry["context_samples"] <= 3
        assert all(m["partner"] is None for m in metas if m["is_context"])


def test_samples_hold_the_catalog_bytes_and_exactly_the_sample_fields(catalog, tmp_path):
    out = tmp_path / "shards"
    build(catalog, out)
    rec = read_recordings(catalog)[0]
    frames = cat.read_frames(catalog, rec.id, columns=["frame_index", "jpeg", "time"]).to_pylist()
    jpegs = {fmt.sample_key(rec.id, f["frame_index"]): f["jpeg"] for f in frames}
    seen = 0
    for path in sorted(out.glob("*.tar")):
        for s in read_shard(path):
            assert list(s["meta"]) == sorted(fmt.SAMPLE_FIELDS) and s["meta"]["key"] == s["key"]
            assert s["meta"]["offset"] == 3 and "." not in s["key"]
            if s["key"] in jpegs:
                assert s["jpg"] == jpegs[s["key"]]
                seen += 1
    assert seen >= len(frames)


def test_members_have_fixed_owner_time_and_no_pax_headers(catalog, tmp_path):
    out = tmp_path / "shards"
    _, manifest = build(catalog, out)
    with tarfile.open(out / manifest["shards"][0]["name"]) as tar:
        members = tar.getmembers()
    assert {(m.mtime, m.uname, m.gname, m.mode) for m in members} == {(0, "playful", "playful", 0o444)}
    assert all(not m.pax_headers for m in members)


def test_fraction_pairs_stay_inside_selected_segments(catalog, tmp_path):
    out = tmp_path / "shards"
    config, _ = build(catalog, out, fraction=0.5, segment_frames=8)
    segments = select_segments(read_recordings(catalog), config)
    expected = {(fmt.sample_key(s.recording, t), fmt.sample_key(s.recording, t + 3))
                for s in segments for t in range(s.start, s.stop - 3)}
    index = pq.read_table(out / fmt.INDEX_FILE).to_pylist()
    assert {(r["key"], r["partner"]) for r in index if r["partner"]} == expected
    assert sum(not r["is_context"] for r in index) == sum(len(s) for s in segments) < 160


def test_encode_meta_is_sorted_compact_and_nan_free():
    meta = {k: None for k in fmt.SAMPLE_FIELDS} | {"key": "a_000001", "time": float("nan"),
                                                   "action": [1.0, float("inf"), 2.0]}
    text = encode_meta(meta).decode()
    assert json.loads(text)["time"] is None and json.loads(text)["action"] == [1.0, None, 2.0]
    assert text == json.dumps(json.loads(text), sort_keys=True, separators=(",", ":"))
    with pytest.raises(ValueError, match="missing"):
        encode_meta({"key": "a_000001"})


def synthetic(keys: list[str], size: int, split: str = "train", partner_of=None) -> list[dict]:
    meta = {k: None for k in fmt.SAMPLE_FIELDS} | {"split": split, "is_context": False, "offset": 2}
    return [{"__key__": k, "jpg": bytes(size), "meta": meta | {"key": k, "partner": (partner_of or {}).get(k)}}
            for k in keys]


def test_long_keys_and_an_oversized_sample_still_size_exactly(tmp_path, caplog):
    keys = ["r" * 120 + f"_{i:06d}" for i in range(4)]  # > 100 bytes: tar adds pax headers
    partners = {keys[0]: keys[2], keys[1]: keys[3]}  # a cut after keys[0] must carry keys[2] along
    samples = synthetic(keys, 5000, partner_of=partners) + synthetic(["v_000000"], 50_000, "val")
    written = [info for info, _ in write_shards(samples, tmp_path, shard_size=32_000)]  # sizes asserted inside
    assert [(i.name, i.samples, i.context_samples) for i in written] == [
        ("train-000000.tar", 1, 1), ("train-000001.tar", 3, 0), ("val-000000.tar", 1, 0)]
    assert [(tmp_path / i.name).stat().st_size for i in written] == [i.bytes for i in written]
    assert written[0].bytes <= 32_000 < written[2].bytes and "over --shard-size" in caplog.text


def test_wids_random_access_over_the_train_index(catalog, tmp_path):
    wids = pytest.importorskip("wids", reason="wids not installed (pip install wids)")
    out = tmp_path / "shards"
    build(catalog, out)
    ds = wids.ShardListDataset(str(out / "train.wids.json"), cache_dir=str(tmp_path / "wids-cache"),
                               transformations=[])
    index = pq.read_table(out / fmt.INDEX_FILE).to_pylist()
    train = [r for r in index if r["split"] == "train"]
    assert len(ds) == len(train)
    for i in (0, len(ds) // 2, len(ds) - 1):
        meta = json.loads(ds[i][".json"].getvalue())  # wids hands members as BytesIO
        assert (meta["key"], meta["is_context"]) == (train[i]["key"], train[i]["is_context"])
        assert ds[i][".jpg"].getvalue()[:2] == b"\xff\xd8"


def test_row_groups_read_selectively_give_the_same_shards(catalog, tmp_path):
    copy = tmp_path / "catalog"
    shutil.copytree(catalog, copy)
    for path in sorted((copy / cat.FRAMES_DIR).glob("*.parquet")):
        pq.write_table(pq.read_table(path), path, row_group_size=8)  # 5 row groups a recording
    options = {"fraction": 0.5, "segment_frames": 8}
    build(catalog, tmp_path / "one", **options)
    build(copy, tmp_path / "many", **options)
    names = sorted(p.name for p in (tmp_path / "one").glob("*.tar"))
    assert len(names) > 1 and names == sorted(p.name for p in (tmp_path / "many").glob("*.tar"))
    for name in names:
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "many" / name).read_bytes()


@pytest.mark.parametrize("name", ["a_000001.jpg", "x" * 100, "x" * 101, "é_000001.json", ""])
@pytest.mark.parametrize("size", [0, 1, 511, 512, 40_000, 8 ** 11 - 1, 8 ** 11])
def test_tar_header_is_tarfiles(name, size):
    info = tarfile.TarInfo(name)
    info.size, info.mode, info.mtime, info.uname, info.gname = size, 0o444, 0, "playful", "playful"
    assert tar_header(name, size) == info.tobuf(tarfile.PAX_FORMAT, tarfile.ENCODING, "surrogateescape")


def tarwriter_bytes(path: Path) -> bytes:
    """The shard's members written again with webdataset.TarWriter: the bytes the writer must match."""
    with tarfile.open(path) as tar:
        members = [(m.name, tar.extractfile(m).read()) for m in tar.getmembers()]
    buf = io.BytesIO()
    with wds.TarWriter(buf, user="playful", group="playful", encoder=False, mtime=0) as w:
        for i in range(0, len(members), 2):
            (jpg_name, jpg), (json_name, data) = members[i:i + 2]
            key = jpg_name.removesuffix(".jpg")
            assert json_name == key + ".json"
            w.write({"__key__": key, "jpg": jpg, "json": data})
    return buf.getvalue()


def mixed_samples() -> list[dict]:
    keys = ["r" * 120 + f"_{i:06d}" for i in range(4)] + ["é_000001"] + [f"s_{i:06d}" for i in range(40)]
    partners = {keys[0]: keys[2], keys[1]: keys[3]} | {keys[i]: keys[i + 2] for i in range(5, len(keys) - 2)}
    samples = synthetic(keys, 0, partner_of=partners)
    for i, s in enumerate(samples):
        s["jpg"] = bytes([i]) * (i * 977 % 6000)  # sizes at and off 512 boundaries, 0 among them
    return samples


def test_shards_are_the_bytes_webdataset_tarwriter_writes(tmp_path):
    written = list(write_shards(mixed_samples(), tmp_path, shard_size=40_000))
    assert len(written) > 3 and any(info.context_samples for info, _ in written)
    for info, _ in written:
        data = (tmp_path / info.name).read_bytes()
        assert data == tarwriter_bytes(tmp_path / info.name), info.name
        assert hashlib.sha256(data).hexdigest() == info.sha256 and len(data) == info.bytes


@pytest.mark.parametrize("writev", ["short", "none"])
def test_short_writes_and_no_writev_give_the_same_bytes(tmp_path, monkeypatch, writev):
    (tmp_path / "plain").mkdir(), (tmp_path / "other").mkdir()
    list(write_shards(mixed_samples(), tmp_path / "plain", shard_size=40_000))
    short = lambda fd, parts: os.write(fd, parts[0])  # a short write: the first buffer only
    monkeypatch.setattr(writer, "_writev", None if writev == "none" else short)
    monkeypatch.setattr(writer._TarStream, "FLUSH_BYTES", 5000)
    list(write_shards(mixed_samples(), tmp_path / "other", shard_size=40_000))
    names = sorted(p.name for p in (tmp_path / "plain").glob("*.tar"))
    assert names and names == sorted(p.name for p in (tmp_path / "other").glob("*.tar"))
    for name in names:
        assert (tmp_path / "plain" / name).read_bytes() == (tmp_path / "other" / name).read_bytes()
