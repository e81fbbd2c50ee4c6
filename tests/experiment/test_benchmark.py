import json

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from playful.experiment.benchmark import DEMO_SECONDS, check_splits
from playful.experiment.config import PRESETS, BenchmarkConfig
from playful.shards.format import INDEX_FILE, MANIFEST_FILE


def _shards(folder, rows):
    folder.mkdir(parents=True)
    pq.write_table(pa.table({"split": [s for s, _ in rows], "env": [e for _, e in rows]}), folder / INDEX_FILE)
    return folder


def test_check_splits_accepts_test_rooms_seen_nowhere_else(tmp_path):
    play = _shards(tmp_path / "play", [("train", "kitchen"), ("val", "office")])
    push = _shards(tmp_path / "push", [("train", "kitchen"), ("val", "kitchen"), ("test", "library")])
    check_splits({"play": play, "push": push})


def test_a_set_without_a_test_split_is_refused(tmp_path):
    push = _shards(tmp_path / "push", [("train", "kitchen"), ("val", "kitchen")])
    with pytest.raises(ValueError, match=r"push.*no test split.*--test-envs"):
        check_splits({"push": push})


def test_test_rooms_seen_in_play_are_refused_by_name(tmp_path):
    play = _shards(tmp_path / "play", [("train", "kitchen"), ("train", "library")])
    push = _shards(tmp_path / "push", [("train", "kitchen"), ("test", "library"), ("test", "atelier")])
    with pytest.raises(ValueError, match=r"test environments library of 'push' also appear in the play data"):
        check_splits({"play": play, "push": push})


def test_test_rooms_seen_in_the_training_demos_are_refused_by_name(tmp_path):
    stack = _shards(tmp_path / "stack", [("train", "office"), ("val", "atelier"), ("test", "atelier")])
    with pytest.raises(ValueError, match=r"atelier of 'stack' also appear in its own train/val split"):
        check_splits({"stack": stack})


def test_a_benchmark_with_test_rooms_in_play_is_refused():
    with pytest.raises(ValueError, match="library"):
        BenchmarkConfig(play_envs=("kitchen", "library"), train_envs=("kitchen",), test_envs=("library",),
                        play_recordings=1, play_seconds=10.0, demos=1, test_demos=1)


@pytest.mark.parametrize("preset", ["cpu", "paper"])
def test_the_full_presets_are_in_the_papers_regime(preset):
    bench = PRESETS[preset].benchmark
    play_frames = len(bench.play_envs) * bench.play_recordings * bench.play_seconds * bench.fps
    demo_frames = bench.demos * DEMO_SECONDS * bench.fps
    assert play_frames >= 20 * demo_frames  # the paper: 30,000 play frames against about 1,400
    assert len(bench.play_envs) >= 15 and len(bench.test_envs) >= 3


def test_a_catalog_of_an_older_format_is_rebuilt_not_refused(synth_catalog, tmp_path):
    """The experiment owns its catalogs: one an older playful made is re-ingested in the current format."""
    from playful.experiment.benchmark import build_from_videos
    from playful.ingest.catalog import CATALOG_JSON, FORMAT_VERSION, read_recordings

    videos = tmp_path / "videos"
    videos.mkdir()
    (videos / "play").symlink_to(synth_catalog.parent / "videos", target_is_directory=True)
    bench = BenchmarkConfig(play_envs=("kitchen",), train_envs=("kitchen",), test_envs=("library",),
                            play_recordings=1, play_seconds=4.0, demos=1, test_demos=1, fps=5.0, size=32)
    data = tmp_path / "data"
    build_from_videos(videos, data, bench, ("library",), {"play"})
    meta = data / "catalog" / "play" / CATALOG_JSON
    older = json.loads(meta.read_text()) | {"format_version": FORMAT_VERSION - 1}
    meta.write_text(json.dumps(older))

    made = build_from_videos(videos, data, bench, ("library",), {"play"})

    assert json.loads(meta.read_text())["format_version"] == FORMAT_VERSION
    rows = read_recordings(data / "catalog" / "play")
    assert len(rows) == 4 and all(r.ok for r in rows)
    assert (made["play"] / MANIFEST_FILE).is_file()
