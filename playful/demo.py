"""``play demo``: the whole path on the synthetic world, sized for a 2-core laptop in under 10 minutes.

    synth (play in 6 rooms, push demos in 4 of them, push demos in an unseen room)
      -> ingest -> shard -> temporal-BYOL pretraining on play
      -> BC from scratch and BC from the play encoder on the push demos
      -> eval on the unseen room -> report.md, arrows.png, curves.png

The numbers are whatever the run gives: the test room is chosen before training and
nothing is tuned on it. Defaults are far smaller than the paper's (64 px crops, a few
hundred steps) so that the CPU finishes; ``DemoConfig`` scales every one of them.
"""

from __future__ import annotations

import contextlib
import json
import logging
import shutil
import time
from dataclasses import asdict
from pathlib import Path
from typing import Callable

from playful.demo_config import METHODS, PLAY_ENVS, TEST_ENV, TRAIN_ENVS, DemoConfig, DemoResult
from playful.demo_report import write_report
from playful.overwrite import Output, check_not_working_folder, check_replaceable, json_record

log = logging.getLogger(__name__)

__all__ = ["DemoConfig", "DemoResult", "demo", "METHODS"]


def demo(config: DemoConfig, on_stage: Callable[[str], None] | None = None,
         on_step: Callable | None = None) -> DemoResult:
    """Run every stage into ``config.out``; ``on_stage(name)`` is told as each one starts."""
    out = _prepare(config)
    timer = _Stages(on_stage)
    with timer("synth"):
        _make_videos(config, out / "videos")
    with timer("ingest"):
        _ingest(out)
    with timer("shard"):
        _shard(out)
    runs = _train_all(config, out, timer, on_step)
    with timer("eval"):
        evals = _evaluate_all(config, out, runs)
    table = {"push": {m: evals[m]["mse"] for m in config.methods}}
    result = DemoResult(str(out), table, evals, timer.seconds)
    with timer("report"):
        result.report = str(write_report(config, out, runs, result))
    _write_record(out, {**asdict(result), "config": _config_record(config)})
    return result


DEMO_FILE, DEMO_FORMAT = "demo.json", "playful-demo"


def _not_a_demo(folder: Path) -> str | None:
    """None when ``folder``'s demo.json is one ``demo`` wrote (at its start, and again at its end)."""
    record, why = json_record(folder / DEMO_FILE)
    if record is None:
        return why
    return None if record.get("format") == DEMO_FORMAT else f"{DEMO_FILE} has format {record.get('format')!r}"


DEMO_FOLDER = Output("a playful demo folder", ("videos", "catalog", "shards", "runs", "report.md", "arrows.png",
                                               "curves.png", DEMO_FILE), _not_a_demo)


def _prepare(config: DemoConfig) -> Path:
    """Empty (--overwrite: a demo folder only) or create ``config.out``, and mark it with demo.json."""
    out = config.out
    if out.exists() and any(out.iterdir()):
        if not config.overwrite:
            raise ValueError(f"{out} is not empty; pass --overwrite to replace it, or another --out")
        check_not_working_folder(out)  # removed and made again
        check_replaceable(out, DEMO_FOLDER)
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    _write_record(out, {"config": _config_record(config)})
    return out


def _config_record(config: DemoConfig) -> dict:
    return {**asdict(config), "out": str(config.out)}


def _write_record(out: Path, record: dict) -> None:
    """demo.json: what marks ``out`` as a demo folder, then the results."""
    (out / DEMO_FILE).write_text(json.dumps({"format": DEMO_FORMAT, **record}, indent=2, default=str) + "\n")


class _Stages:
    """Times named stages and reports their start."""

    def __init__(self, on_stage):
        self.on_stage, self.seconds = on_stage, {}

    @contextlib.contextmanager
    def __call__(self, name: str):
        if self.on_stage:
            self.on_stage(name)
        start = time.perf_counter()
        yield
        self.seconds[name] = round(self.seconds.get(name, 0.0) + time.perf_counter() - start, 2)


def _make_videos(config: DemoConfig, videos: Path) -> None:
    from playful.synth import SynthConfig, synth

    synth(SynthConfig(out=videos / "play", kind="play", recordings=config.play_recordings,
                      seconds=config.play_seconds, env=PLAY_ENVS, seed=config.seed))
    synth(SynthConfig(out=videos / "push-train", kind="push", recordings=config.push_demos, seconds=8,
                      env=TRAIN_ENVS, seed=config.seed + 1))
    synth(SynthConfig(out=videos / "push-test", kind="push", recordings=config.test_demos, seconds=8,
                      env=(TEST_ENV,), seed=config.seed + 2, first_number=config.push_demos + 1))


def _ingest(out: Path) -> None:
    from playful.ingest import IngestConfig, ingest

    for videos, catalog, task in (("play", "play", "play"), ("push-train", "push", "push"),
                                  ("push-test", "push", "push")):
        summary = ingest(IngestConfig(videos=out / "videos" / videos, out=out / "catalog" / catalog, fps=10,
                                      size=96, task=task))
        if summary.failed:
            raise RuntimeError(f"ingest of {out / 'videos' / videos} failed: {summary.failed[0].error}")


def _shard(out: Path) -> None:
    from playful.shards import ShardConfig, shard

    shard(ShardConfig(catalog=out / "catalog" / "play", out=out / "shards" / "play", val=0.1, task="play"))
    shard(ShardConfig(catalog=out / "catalog" / "push", out=out / "shards" / "push", val=0.0, task="push",
                      test_envs=(TEST_ENV,)))


def _train_all(config: DemoConfig, out: Path, timer: _Stages, on_step) -> dict[str, dict[str, Path]]:
    """Per method: its pretraining run (if any) and its BC run."""
    from playful.train import TrainConfig, train

    common = dict(image_size=config.image_size, batch_size=config.batch_size, workers=config.workers,
                  seed=config.seed, log_every=5)
    runs: dict[str, dict[str, Path]] = {}
    for method in config.methods:
        objective, init = METHODS[method]
        runs[method] = {}
        if objective is not None:
            with timer(f"pretrain {method}"):
                pre = out / "runs" / f"{objective}"
                train(TrainConfig(shards=out / "shards" / "play", objective=objective, out=pre,
                                  steps=config.pretrain_steps, **common), on_step=on_step)
            runs[method]["pretrain"] = pre
        with timer(f"bc {method}"):
            bc = out / "runs" / ("bc-scratch" if objective is None else f"bc-from-{objective}")
            train(TrainConfig(shards=out / "shards" / "push", objective="bc", out=bc, steps=config.bc_steps,
                              init=str(runs[method]["pretrain"]) if init == "pretrain" else "scratch", **common),
                  on_step=on_step)
        runs[method]["bc"] = bc
    return runs


def _evaluate_all(config: DemoConfig, out: Path, runs: dict) -> dict[str, dict]:
    from playful.train import EvalConfig, evaluate

    return {m: evaluate(EvalConfig(run=runs[m]["bc"], shards=out / "shards" / "push", split="test")).to_json_dict()
            for m in config.methods}
