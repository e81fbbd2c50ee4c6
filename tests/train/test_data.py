"""Training batches: stacking, epochs, and the (epoch, batch) position that makes resume exact."""

from __future__ import annotations

from itertools import islice

import pytest
import torch

from playful.train import TrainConfig
from playful.train.data import DataState, batches, open_shards, stack_batch


def config(shards, **kw):
    return TrainConfig(shards=shards, **{"objective": "bc", "batch_size": 16, "workers": 0, "shuffle": 30, **kw})


def test_stream_restarted_at_a_position_continues_identically(play_shards):
    shards = open_shards(play_shards)
    state = DataState()
    first = [b["key"] for b in islice(batches(config(play_shards), "actions", shards, state), 9)]
    assert state.epoch >= 1  # 117 train actions / 16 -> 7 batches an epoch: 9 batches cross into epoch 1
    again = DataState()
    stream = batches(config(play_shards), "actions", shards, again)
    head = [b["key"] for b in islice(stream, 4)]
    resumed = DataState(again.epoch, again.batch)
    tail = [b["key"] for b in islice(batches(config(play_shards), "actions", shards, resumed), 5)]
    assert head + tail == first
    assert first[0] != first[7]  # epoch 1 is shuffled differently from epoch 0


def test_epochs_cover_the_split_once(play_shards):
    shards = open_shards(play_shards)
    state = DataState()
    keys = [k for b in islice(batches(config(play_shards), "actions", shards, state), 7) for k in b["key"]]
    assert len(keys) == len(set(keys)) == 112  # 7 full batches of the 117 valid train actions, none twice


def test_workers_give_the_same_stream_on_restart(play_shards):
    shards = open_shards(play_shards)
    cfg = config(play_shards)
    a = [b["key"] for b in islice(batches(cfg, "actions", shards, DataState(), workers=1), 3)]
    b = [b["key"] for b in islice(batches(cfg, "actions", shards, DataState(), workers=1), 3)]
    assert a == b


def test_default_workers_follow_the_device(monkeypatch):
    from playful.train import config as config_module

    monkeypatch.setattr(config_module, "available_cores", lambda: 2)
    assert TrainConfig().worker_count("cpu") == 0 and TrainConfig().worker_count("cuda") == 1
    monkeypatch.setattr(config_module, "available_cores", lambda: 16)
    assert TrainConfig().worker_count("cpu") == 1 and TrainConfig().worker_count("cuda") == 4
    assert TrainConfig(workers=3).worker_count("cpu") == 3


def test_stack_batch_resizes_frames_of_another_size():
    a = {"key": "a", "image": torch.zeros(3, 96, 128, dtype=torch.uint8)}
    b = {"key": "b", "image": torch.full((3, 72, 128), 200, dtype=torch.uint8)}  # a 16:9 recording
    batch = stack_batch([a, b])
    assert batch["image"].shape == (2, 3, 96, 128) and batch["key"] == ["a", "b"]
    assert (batch["image"][1] == 200).all()


def test_open_shards_names_a_missing_manifest(tmp_path):
    with pytest.raises(ValueError, match=r"manifest\.json: cannot read the shard manifest"):
        open_shards(tmp_path)
