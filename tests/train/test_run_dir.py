"""The run folder stays clean: debris of a killed save goes, a run that never saved is replaced, and
--overwrite replaces only a run folder."""

from __future__ import annotations

import json
import re

import pytest

from playful.train import TrainConfig, train
from playful.train.checkpoint import CHECKPOINT, ENCODER, POLICY

TINY = dict(objective="ae", steps=2, batch_size=8, image_size=64, workers=0, shuffle=50, log_every=1,
            checkpoint_every=2)


def tiny(shards, out, **kw) -> TrainConfig:
    return TrainConfig(shards=shards, out=out, **{**TINY, **kw})


def tree(folder) -> dict:
    return {str(p.relative_to(folder)): None if p.is_dir() else p.read_bytes() for p in sorted(folder.rglob("*"))}


class Stopped(Exception):
    pass


def stop_at_first_step(info):
    raise Stopped


@pytest.mark.slow
def test_temporary_files_of_a_killed_save_are_removed_on_the_next_start(play_shards, tmp_path):
    out = tmp_path / "run"
    train(tiny(play_shards, out))
    debris = [out / f".{CHECKPOINT}.tmp-4194301", out / f".{ENCODER}.tmp-12", out / ".metrics.jsonl.tmp"]
    for path in debris:
        path.write_bytes(b"half a checkpoint")
    keep = out / ".checkpoint.pt.tmp-notapid"  # not a name save() writes: left alone
    keep.write_bytes(b"?")
    summary = train(tiny(play_shards, out, steps=3, resume=True))
    assert summary.resumed_from == 2
    assert [p for p in debris if p.exists()] == [] and keep.exists()
    fresh = tmp_path / "fresh"  # a folder with nothing but debris is a new run's
    fresh.mkdir()
    (fresh / f".{POLICY}.tmp-7").write_bytes(b"x")
    train(tiny(play_shards, fresh, objective="bc", steps=1))
    assert not (fresh / f".{POLICY}.tmp-7").exists() and (fresh / POLICY).exists()


@pytest.mark.slow
@pytest.mark.parametrize("log_every", [1, 10])  # 10: the run stopped with config.json alone
@pytest.mark.parametrize("resume", [False, True])
def test_a_run_that_stopped_before_its_first_checkpoint_is_run_again_without_overwrite(play_shards, tmp_path,
                                                                                        log_every, resume):
    out = tmp_path / "run"
    with pytest.raises(Stopped):
        train(tiny(play_shards, out, steps=4, checkpoint_every=4, log_every=log_every), on_step=stop_at_first_step)
    left = sorted(p.name for p in out.iterdir() if p.name != "tensorboard")
    assert left == (["config.json", "metrics.jsonl"] if log_every == 1 else ["config.json"])
    summary = train(tiny(play_shards, out, steps=3, resume=resume))
    assert summary.resumed_from == 0 and summary.steps == 3
    rows = [json.loads(line)["step"] for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert rows == [1, 2, 3]  # the stopped run's rows went with it
    assert json.loads((out / "config.json").read_text())["config"]["steps"] == 3


def test_a_run_with_weights_is_still_refused_without_resume_or_overwrite(play_shards, tmp_path):
    out = tmp_path / "run"
    train(tiny(play_shards, out))
    (out / CHECKPOINT).unlink()  # encoder.pt alone: a finished run all the same
    with pytest.raises(ValueError, match=rf"{re.escape(str(out))} already holds a run \(config.json, metrics.jsonl, "
                                         r"encoder.pt\); pass another --out, or --overwrite"):
        train(tiny(play_shards, out))


def test_a_config_json_playful_did_not_write_is_never_replaced(play_shards, tmp_path):
    out = tmp_path / "project"
    out.mkdir()
    (out / "config.json").write_text('{"name": "my project"}')
    (out / "main.py").write_text("print()")
    before = tree(out)
    with pytest.raises(ValueError, match=rf"{re.escape(str(out))} holds config.json but is not a playful run folder "
                                         r"\(config.json is not a playful run's .*\); choose another --out"):
        train(tiny(play_shards, out))
    with pytest.raises(ValueError, match=rf"--out {re.escape(str(out))} is not a playful run folder \(config.json is "
                                         r"not a playful run's .*\); it holds config.json, main.py\. playful "
                                         r"replaces only a playful run folder or an empty folder"):
        train(tiny(play_shards, out, overwrite=True))
    assert tree(out) == before


def test_overwrite_refuses_a_folder_of_other_files_named_like_run_files(play_shards, tmp_path):
    out = tmp_path / "models"
    out.mkdir()
    (out / POLICY).write_bytes(b"someone's policy")
    (out / "README.txt").write_text("mine")
    before = tree(out)
    with pytest.raises(ValueError, match=rf"--out {re.escape(str(out))} is not a playful run folder "
                                         r"\(no config.json\); it holds README.txt, policy.pt"):
        train(tiny(play_shards, out, overwrite=True))
    assert tree(out) == before


@pytest.mark.slow
def test_overwrite_replaces_a_run_folder_but_not_one_holding_other_files(play_shards, tmp_path):
    out = tmp_path / "run"
    train(tiny(play_shards, out))
    (out / "eval-val.json").write_text("{}")  # play eval's and play experiment's files belong to the run
    (out / "error.json").write_text("{}")
    (out / "probe-play.json").write_text("{}")
    assert train(tiny(play_shards, out, steps=1, overwrite=True)).steps == 1
    (out / "notes.txt").write_text("mine")
    before = tree(out)
    with pytest.raises(ValueError, match=r"holds a playful run folder and also notes.txt, which playful did not "
                                         r"write there"):
        train(tiny(play_shards, out, steps=1, overwrite=True))
    assert tree(out) == before
