"""Discovery: video files found, GoPro chapters joined, content-derived ids, duplicates."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import pytest

from playful.ingest.discover import ID_CHUNK, chapter_key, discover, recording_id


def put(root: Path, rel: str, data: bytes | None = None) -> Path:
    """A file of plain bytes (discovery needs no valid video); content defaults to its name."""
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(rel.encode() if data is None else data)
    return path


@pytest.fixture
def tree(tmp_path) -> Path:
    root = tmp_path / "videos"
    # GX chapters written out of order
    for rel in ("kitchen/GX030001.MP4", "kitchen/GX010001.MP4", "kitchen/GX020001.MP4",
                "kitchen/GOPR0002.MP4", "kitchen/GP020002.MP4", "kitchen/GP010002.MP4",
                "office/GH010003.mp4", "office/GH020003.MP4", "office/GX010003.MP4",
                "office/clip.MoV", "office/a.M4V", "office/b.mkv", "office/c.Avi",
                "top.mp4",
                # ignored: not videos, hidden, our temporary files
                "kitchen/GX010001.THM", "kitchen/GL010001.LRV", "kitchen/notes.txt",
                ".cache/x.mp4", "office/.hidden.mp4", "office/.trash/y.mp4",
                "office/GX010009.MP4.partial"):
        put(root, rel)
    return root


def names(recs):
    return [(r.env, r.name, [p.name for p in r.paths]) for r in recs]


def test_tree_is_grouped_sorted_and_filtered(tree):
    recs = discover(tree)
    assert names(recs) == [
        ("kitchen", "GOPR0002", ["GOPR0002.MP4", "GP010002.MP4", "GP020002.MP4"]),
        ("kitchen", "GX010001", ["GX010001.MP4", "GX020001.MP4", "GX030001.MP4"]),
        ("office", "GH010003", ["GH010003.mp4", "GH020003.MP4"]),  # GH and GX 0003 differ
        ("office", "GX010003", ["GX010003.MP4"]),
        ("office", "a", ["a.M4V"]),
        ("office", "b", ["b.mkv"]),
        ("office", "c", ["c.Avi"]),
        ("office", "clip", ["clip.MoV"]),
        ("videos", "top", ["top.mp4"]),  # directly in root: the root's own name
    ]
    assert all(r.task == "play" and r.paths[0].is_absolute() for r in recs)
    assert len({r.id for r in recs}) == len(recs)
    assert discover(tree) == recs  # deterministic


def test_env_and_task_overrides(tree):
    recs = discover(tree, env="lab", task="push")
    assert {(r.env, r.task) for r in recs} == {("lab", "push")}
    with pytest.raises(ValueError, match="env"):
        discover(tree, env="")


def test_chapter_names():
    assert chapter_key("GX020001") == ("GX", "0001", 2)
    assert chapter_key("gh010042") == ("GH", "0042", 1)
    assert chapter_key("GOPR0007") == ("GOPR", "0007", 1)
    assert chapter_key("GP010007") == ("GOPR", "0007", 2)
    assert chapter_key("GX000001") is None and chapter_key("GX01001") is None
    assert chapter_key("clip") is None


def test_chapters_join_only_within_a_folder(tmp_path):
    for rel in ("a/GX010001.MP4", "a/GX020001.MP4", "b/GX020001.MP4"):
        put(tmp_path, rel)
    assert names(discover(tmp_path)) == [("a", "GX010001", ["GX010001.MP4", "GX020001.MP4"]),
                                         ("b", "GX020001", ["GX020001.MP4"])]


def test_lone_and_gapped_chapters_are_logged(tmp_path, caplog):
    for rel in ("GX020005.MP4", "GX010006.MP4", "GX030006.MP4"):
        put(tmp_path, rel)
    with caplog.at_level(logging.WARNING, "playful.ingest.discover"):
        recs = discover(tmp_path)
    assert [[p.name for p in r.paths] for r in recs] == [
        ["GX010006.MP4"], ["GX020005.MP4"], ["GX030006.MP4"]]
    text = caplog.text
    assert "GX020005.MP4: chapter 2 without chapter 1" in text
    assert "chapters 2..2 are missing" in text


def test_single_file_root(tree):
    path = tree / "kitchen" / "GX020001.MP4"
    (rec,) = discover(path)
    assert (rec.paths, rec.env, rec.name) == ((path,), "kitchen", "GX020001")
    with pytest.raises(ValueError, match="not a video"):
        discover(tree / "kitchen" / "notes.txt")
    with pytest.raises(ValueError, match="no such file"):
        discover(tree / "missing")


def test_id_survives_moving_the_folder(tree, tmp_path):
    moved = tmp_path / "elsewhere" / "renamed"
    shutil.copytree(tree, moved)
    before = {(r.env, r.name): r.id for r in discover(tree)}
    after = {(r.env, r.name): r.id for r in discover(moved)}
    before[("renamed", "top")] = before.pop(("videos", "top"))  # env follows the root's name
    assert after == before


def test_id_changes_with_any_end_byte_or_size(tmp_path):
    small = put(tmp_path, "s.mp4", b"x" * 1000)
    big = put(tmp_path, "b.mp4", bytes(3 * ID_CHUNK))
    ids = {recording_id([small]), recording_id([big])}
    small.write_bytes(b"x" * 999 + b"y")
    ids.add(recording_id([small]))
    small.write_bytes(b"x" * 1001)
    ids.add(recording_id([small]))
    for pos in (0, 3 * ID_CHUNK - 1):  # first and last byte of the 3 MiB file
        data = bytearray(3 * ID_CHUNK)
        data[pos] = 1
        big.write_bytes(bytes(data))
        ids.add(recording_id([big]))
    assert len(ids) == 6
    assert all(len(i) == 16 and int(i, 16) >= 0 for i in ids)


def test_id_depends_on_chapter_order(tmp_path):
    a, b = put(tmp_path, "GX010001.MP4"), put(tmp_path, "GX020001.MP4")
    assert recording_id([a, b]) != recording_id([b, a]) != recording_id([a])


def test_empty_and_unreadable_files_get_ids(tmp_path, caplog):
    empty = put(tmp_path, "e/empty.mp4", b"")
    (rec,) = discover(empty)
    assert len(rec.id) == 16
    with caplog.at_level(logging.WARNING, "playful.ingest.discover"):
        missing = [recording_id([tmp_path / "gone1.mp4"]), recording_id([tmp_path / "gone2.mp4"])]
    assert missing[0] != missing[1]  # unreadable: from the path, never merged as duplicates
    assert "gone1.mp4: cannot read" in caplog.text


def test_byte_identical_copies_keep_the_first(tmp_path, caplog):
    put(tmp_path, "b/GX010001.MP4", b"same bytes")
    put(tmp_path, "a/GX010001.MP4", b"same bytes")
    put(tmp_path, "c/other.mp4", b"other bytes")
    with caplog.at_level(logging.WARNING, "playful.ingest.discover"):
        recs = discover(tmp_path)
    assert [(r.env, r.name) for r in recs] == [("a", "GX010001"), ("c", "other")]
    assert "b/GX010001.MP4 has the same content as" in caplog.text
    assert "a/GX010001.MP4" in caplog.text
