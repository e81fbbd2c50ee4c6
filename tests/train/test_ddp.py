"""DDP on the CPU: two gloo processes launched as torchrun would, reading disjoint shards, ending equal."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from playful.train import TrainConfig

pytestmark = pytest.mark.slow  # three two-rank runs


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank_main(rank: int, world: int, port: int, shards: str, out: str, report: str) -> None:
    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    torch.set_num_threads(1)
    from playful.train import train

    keys: list[str] = []

    def record(info):
        keys.extend(info.batch["key"])
        if info.step == info.steps:
            torch.save(info.model.state_dict(), Path(report) / f"weights-{rank}.pt")

    config = TrainConfig(shards=shards, out=out, objective="temporal-byol", steps=3, batch_size=8, image_size=64,
                         workers=0, shuffle=20, log_every=1)
    train(config, on_step=record)
    (Path(report) / f"keys-{rank}.json").write_text(json.dumps(keys))


def test_two_ranks_read_disjoint_shards_and_end_with_identical_weights(play_shards, tmp_path):
    manifest = json.loads((play_shards / "manifest.json").read_text())
    assert sum(s["split"] == "train" for s in manifest["shards"]) >= 2  # one shard per rank at least
    port = _free_port()
    mp.start_processes(_rank_main, args=(2, port, str(play_shards), str(tmp_path / "run"), str(tmp_path)), nprocs=2,
                       join=True, start_method="spawn")
    keys = [set(json.loads((tmp_path / f"keys-{r}.json").read_text())) for r in range(2)]
    assert len(keys[0]) == len(keys[1]) == 24  # 3 steps x 8 pairs each, no repeats within a rank
    assert not keys[0] & keys[1]
    a, b = (torch.load(tmp_path / f"weights-{r}.pt", weights_only=True) for r in range(2))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2, 3]  # rank 0 alone writes the run
    assert (tmp_path / "run" / "encoder.pt").exists()


def _bc_rank(rank: int, world: int, port: int, shards: str, out: str, report: str) -> None:
    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    torch.set_num_threads(1)
    from playful.train import train

    train(TrainConfig(shards=shards, out=out, objective="bc", steps=2, batch_size=8, image_size=64, workers=0,
                      shuffle=20, log_every=1, val_every=1))


def test_two_ranks_validate_the_whole_val_split_once(play_shards, tmp_path):
    from playful.train import EvalConfig, evaluate

    manifest = json.loads((play_shards / "manifest.json").read_text())
    assert sum(s["split"] == "val" for s in manifest["shards"]) == 1  # rank 0 scores all of val, rank 1 nothing
    run = tmp_path / "run"
    mp.start_processes(_bc_rank, args=(2, _free_port(), str(play_shards), str(run), str(tmp_path)), nprocs=2,
                       join=True, start_method="spawn")
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [(r["step"], "val_mse" in r) for r in rows] == [(1, True), (2, True)]
    # the ranks' summed errors: the whole split's figure, as play eval finds it
    assert rows[-1]["val_mse"] == pytest.approx(evaluate(EvalConfig(run=run, shards=play_shards, split="val")).mse,
                                                rel=1e-5)


def _refused_rank(rank: int, world: int, port: int, shards: str, out: str, report: str) -> None:
    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    from playful.train import train

    try:
        train(TrainConfig(shards=shards, out=out, objective="ae", steps=1, batch_size=8, image_size=64, workers=0))
    except ValueError as exn:
        (Path(report) / f"error-{rank}.txt").write_text(str(exn))


def test_every_rank_refuses_an_existing_run_instead_of_waiting(play_shards, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("{}")
    mp.start_processes(_refused_rank, args=(2, _free_port(), str(play_shards), str(run), str(tmp_path)), nprocs=2,
                       join=True, start_method="spawn")  # returns: nobody is left at a barrier
    for rank in range(2):
        assert "holds config.json but is not a playful run folder" in (tmp_path / f"error-{rank}.txt").read_text()
