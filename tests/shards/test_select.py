"""Selection: splits by recording, nested train fractions by segments, and the error cases."""

from __future__ import annotations

import hashlib
import random
from itertools import pairwise

import pytest

from playful.ingest.catalog import RecordingRow
from playful.shards.config import ShardConfig
from playful.shards.format import SPLITS
from playful.shards.select import assign_splits, segment_bounds, select_segments

FRACTIONS = (0.01, 0.10, 0.25, 0.50, 1.0)


def recording(name: str, env: str = "kitchen", frames: int = 300, task: str = "play",
              status: str = "ok") -> RecordingRow:
    """A catalog row with what selection reads; the other columns are left unset."""
    rid = hashlib.sha256(f"{env}/{name}".encode()).hexdigest()[:16]
    return RecordingRow(id=rid, name=name, source_files=(f"{name}.MP4",), env=env, task=task, status=status,
                        settings="{}", software_version="test", frames_kept=frames)


@pytest.fixture
def catalog() -> list[RecordingRow]:
    """~20 recordings of 100-1000 frames over three envs, plus rows that must not take part."""
    rng = random.Random(7)
    rows = [recording(f"GX01{k:04d}", env=("kitchen", "desk", "garden")[k % 3], frames=rng.randint(100, 1000))
            for k in range(20)]
    rows += [recording("GX019001", status="error", frames=0), recording("GX019002", frames=0),
             recording("GX019003", task="push", frames=500)]
    return rows


def frames_of(segments, split: str) -> set[tuple[str, int]]:
    return {(s.recording, f) for s in segments if s.split == split for f in range(s.start, s.stop)}


def test_fractions_are_nested_and_one_is_everything(catalog):
    sets = [frames_of(select_segments(catalog, ShardConfig(fraction=f, val=0.15, test=0.15)), "train")
            for f in FRACTIONS]
    assert all(small < big for small, big in pairwise(sets))
    usable = [r for r in catalog if r.frames_kept and r.task == "play" and r.status == "ok"]
    splits = assign_splits(usable, val=0.15, test=0.15, test_envs=(), seed=0)
    everything = {(r.id, f) for r in catalog if splits.get(r.id) == "train" and r.task == "play"
                  for f in range(r.frames_kept)}
    assert sets[-1] == everything


@pytest.mark.parametrize("segment_frames", [16, 64, 200])
def test_selected_share_is_within_one_segment_of_the_target(catalog, segment_frames):
    total = len(frames_of(select_segments(catalog, ShardConfig(segment_frames=segment_frames)), "train"))
    for f in FRACTIONS:
        config = ShardConfig(fraction=f, segment_frames=segment_frames)
        got = len(frames_of(select_segments(catalog, config), "train"))
        # taken whole segments until the target is reached; a segment is < 1.5 * segment_frames
        assert f * total <= got < f * total + 1.5 * segment_frames


def test_val_and_test_are_whole_and_the_same_for_every_fraction(catalog):
    runs = [select_segments(catalog, ShardConfig(fraction=f, val=0.2, test=0.2, seed=3)) for f in FRACTIONS]
    held = [[s for s in run if s.split != "train"] for run in runs]
    assert held[0] and all(h == held[0] for h in held)
    by_id = {r.id: r for r in catalog}
    assert all(s.start == 0 and s.stop == by_id[s.recording].frames_kept for s in held[0])
    assert len({s.recording for s in held[0]}) == len(held[0])  # one segment per recording


def test_splits_are_disjoint_by_recording_and_cover_the_eligible(catalog):
    segments = select_segments(catalog, ShardConfig(val=0.2, test=0.2, seed=1))
    owner: dict[str, set[str]] = {}
    for s in segments:
        owner.setdefault(s.recording, set()).add(s.split)
    assert all(len(v) == 1 for v in owner.values())
    eligible = {r.id for r in catalog
                if r.status == "ok" and r.task == "play" and r.frames_kept > 0}
    assert set(owner) == eligible
    assert {next(iter(v)) for v in owner.values()} == set(SPLITS)


def test_segments_are_contiguous_inside_the_recording_and_ordered(catalog):
    by_id = {r.id: r for r in catalog}
    rank = {r.id: (r.env, r.name, r.id) for r in catalog}
    segments = select_segments(catalog, ShardConfig(fraction=0.3, val=0.1, test=0.1, segment_frames=32))
    assert all(0 <= s.start < s.stop <= by_id[s.recording].frames_kept for s in segments)
    keys = [(SPLITS.index(s.split), rank[s.recording], s.start) for s in segments]
    assert keys == sorted(keys)
    for a, b in pairwise(segments):
        if a.recording == b.recording:
            assert a.stop < b.start  # touching segments were merged, none overlap


def test_test_envs_hold_out_whole_environments(catalog):
    splits = assign_splits(catalog, val=0.2, test=0.0, test_envs=("garden",), seed=0)
    assert all((splits[r.id] == "test") == (r.env == "garden") for r in catalog)
    assert {"train", "val"} <= set(splits.values())
    with pytest.raises(ValueError, match=r"attic.*envs: desk, garden, kitchen"):
        assign_splits(catalog, val=0.1, test=0.0, test_envs=("attic",), seed=0)
    with pytest.raises(ValueError, match="left for train"):
        select_segments(catalog, ShardConfig(test_envs=("garden", "desk", "kitchen")))


@pytest.mark.parametrize("seed", range(20))
def test_small_catalogs_still_get_every_split_asked_for(seed):
    three = [recording(f"GX{k}") for k in range(3)]
    got = assign_splits(three, val=0.01, test=0.01, test_envs=(), seed=seed)
    assert sorted(got.values()) == ["test", "train", "val"]
    two = three[:2]
    assert sorted(assign_splits(two, val=0.9, test=0.0, test_envs=(), seed=seed).values()) == ["train", "val"]
    # too few for all three: train first, then val
    assert sorted(assign_splits(two, val=0.5, test=0.4, test_envs=(), seed=seed).values()) == ["train", "val"]
    assert list(assign_splits(three[:1], val=0.5, test=0.4, test_envs=(), seed=seed).values()) == ["train"]
    assert set(assign_splits(three, val=0.0, test=0.0, test_envs=(), seed=seed).values()) == {"train"}


def test_split_of_a_recording_survives_adding_recordings(catalog):
    before = assign_splits(catalog[:20], val=0.2, test=0.2, test_envs=(), seed=5)
    after = assign_splits(catalog[:20] + [recording(f"NEW{k}") for k in range(30)],
                          val=0.2, test=0.2, test_envs=(), seed=5)
    assert all(after[i] == s for i, s in before.items())


def test_same_inputs_same_output_and_seed_changes_the_choice(catalog):
    config = ShardConfig(fraction=0.25, val=0.2, test=0.1, seed=11)
    shuffled = catalog[::-1]
    assert select_segments(catalog, config) == select_segments(shuffled, config)
    other = select_segments(catalog, ShardConfig(fraction=0.25, val=0.2, test=0.1, seed=12))
    assert frames_of(other, "train") != frames_of(select_segments(catalog, config), "train")
    assert assign_splits(catalog, val=0.3, test=0.3, test_envs=(), seed=0) != \
        assign_splits(catalog, val=0.3, test=0.3, test_envs=(), seed=1)


def test_unknown_task_names_the_tasks_there_are(catalog):
    with pytest.raises(ValueError, match=r"'pour'.*play \(20 usable\), push \(1 usable\)"):
        select_segments(catalog, ShardConfig(task="pour"))
    with pytest.raises(ValueError, match="tasks in the catalog: none"):
        select_segments([], ShardConfig())
    push = select_segments(catalog, ShardConfig(task="push", val=0.5))
    assert [(s.split, s.start, s.stop) for s in push] == [("train", 0, 500)]


def test_bad_arguments_are_refused(catalog):
    with pytest.raises(ValueError, match="unique"):
        assign_splits(catalog[:2] + catalog[:1], val=0.1, test=0.0, test_envs=(), seed=0)
    with pytest.raises(ValueError, match="sum below 1"):
        assign_splits(catalog, val=0.6, test=0.6, test_envs=(), seed=0)
    with pytest.raises(ValueError, match="not both"):
        assign_splits(catalog, val=0.1, test=0.1, test_envs=("desk",), seed=0)
    with pytest.raises(ValueError, match="segment_frames >= 1"):
        segment_bounds(10, 0)


@pytest.mark.parametrize(("frames", "size", "expected"), [
    (0, 64, []),
    (10, 64, [(0, 10)]),
    (128, 64, [(0, 64), (64, 128)]),
    (160, 64, [(0, 64), (64, 128), (128, 160)]),   # a tail of half a segment stays
    (150, 64, [(0, 64), (64, 150)]),               # a shorter tail joins the previous segment
    (7, 3, [(0, 3), (3, 7)]),
])
def test_segment_bounds(frames, size, expected):
    assert segment_bounds(frames, size) == expected
