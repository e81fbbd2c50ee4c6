"""The experiment's data: videos (synthetic, or the user's) -> catalogs -> the shard sets every arm reads.

    DATA/videos/play/<env>/...          play recordings
    DATA/videos/<task>/<env>/...         the task's demonstrations, training rooms and test rooms
    DATA/videos/<task>-2x/<env>/...      as many demonstrations again (the 2x ablation), optional
    DATA/catalog/{play,<task>,<task>-2x}
    DATA/shards/{play,play-fP,<task>,<task>-2x}   (``SHARD_SETS``)

Every step resumes: synthesis by its completion marker, ingest by the catalog's
state, shards by their manifest. The test split is whole environments (``test_envs``);
``check_splits`` refuses a set without one, or whose test rooms appear in play or in
the training demonstrations, naming the overlap.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import pyarrow.parquet as pq

from playful.experiment.arms import FRACTIONS
from playful.experiment.config import TASKS, BenchmarkConfig
from playful.atomic import write_json_atomic
from playful.shards.format import INDEX_FILE, MANIFEST_FILE

log = logging.getLogger(__name__)

__all__ = ["SHARD_SETS", "Data", "check_splits", "prepare_data", "split_envs", "synthesize"]

PLAY_SETS = tuple("play" if p == 100 else f"play-f{p}" for p in FRACTIONS)
SHARD_SETS = (*PLAY_SETS, *TASKS, *(f"{t}-2x" for t in TASKS))
SYNTH_DONE = "synth.json"
SOURCE_FILE = "source.json"
PLAY_VAL = 0.1
DEMO_SECONDS = 10.0  # the longest a demonstration may last (a push or a stack takes about 3-8 s)


@dataclass(frozen=True)
class Data:
    """Where the shard sets are, and where the videos with synthetic truth are (None: not synthetic)."""

    shards: dict[str, Path]  # set name -> folder, only the sets that exist
    videos: Path | None
    synthetic: bool

    def path(self, name: str) -> Path | None:
        return self.shards.get(name)


def synthesize(bench: BenchmarkConfig, videos: Path, on_stage: Callable[[str], None] = lambda s: None) -> None:
    """The synthetic benchmark's videos in the layout above; a finished part is kept, a killed one redone."""
    from playful.synth import SynthConfig, synth

    n_play = len(bench.play_envs) * bench.play_recordings
    parts = [("play", "play", n_play, bench.play_envs, 1, bench.play_seconds)]
    for k, task in enumerate(TASKS):
        parts += [(f"{task}/train", task, bench.demos, bench.train_envs, 1, DEMO_SECONDS),
                  (f"{task}/test", task, bench.test_demos, bench.test_envs, 2 * bench.demos + 1, DEMO_SECONDS),
                  (f"{task}-2x/train", task, bench.demos, bench.train_envs, bench.demos + 1, DEMO_SECONDS)]
    for seed_offset, (folder, kind, count, envs, first, seconds) in enumerate(parts):
        out = videos / folder
        if (out / SYNTH_DONE).exists():
            continue
        on_stage(f"synth {folder}")
        synth(SynthConfig(out=out, kind=kind, recordings=count, seconds=seconds, env=envs,
                          seed=bench.seed * 1000 + seed_offset, first_number=first, overwrite=True))


def _older_format(catalog: Path) -> bool:
    """A catalog this experiment made with an older playful, which ingest refuses to write into."""
    from playful.ingest.catalog import CATALOG_JSON, FORMAT_VERSION

    try:
        return json.loads((catalog / CATALOG_JSON).read_text()).get("format_version") != FORMAT_VERSION
    except (OSError, ValueError, AttributeError):
        return False


def _ingest(videos: Path, catalog: Path, task: str, bench: BenchmarkConfig) -> None:
    from playful.ingest import IngestConfig, ingest

    # The experiment owns its catalogs, so one of an older format is rebuilt rather than refused;
    # the runs are named by their configuration, not the catalog's bytes, and are kept.
    rebuild = _older_format(catalog)
    if rebuild:
        log.warning("%s: made by an older playful; re-ingesting it in the current format", catalog)
    summary = ingest(IngestConfig(videos=videos, out=catalog, fps=bench.fps, size=bench.size, task=task,
                                  overwrite=rebuild))
    for row in summary.failed:
        log.warning("%s: %s", row.id, row.error)
    if summary.failed and not summary.ok and not summary.skipped:
        raise RuntimeError(f"ingest of {videos} failed: {summary.failed[0].error}")


def _shard(catalog: Path, out: Path, task: str, *, test_envs: tuple[str, ...], val: float,
           fraction: float = 1.0) -> None:
    from playful.shards import ShardConfig, shard

    shard(ShardConfig(catalog=catalog, out=out, task=task, val=val, test_envs=test_envs, fraction=fraction,
                      overwrite=True))


def build_from_videos(videos: Path, data: Path, bench: BenchmarkConfig, test_envs: tuple[str, ...],
                      sets: set[str], on_stage: Callable[[str], None] = lambda s: None) -> dict[str, Path]:
    """Ingest and shard what ``sets`` needs from ``videos`` (the layout above); returns the sets made."""
    made: dict[str, Path] = {}
    catalogs = data / "catalog"
    if sets & set(PLAY_SETS):
        if not (videos / "play").is_dir():
            raise ValueError(f"{videos / 'play'}: no play videos (expected {videos}/play/<env>/...)")
        on_stage("ingest play")
        _ingest(videos / "play", catalogs / "play", "play", bench)
    for name in SHARD_SETS:
        if name not in sets:
            continue
        task = name.split("-")[0]
        if name in PLAY_SETS:
            percent = 100 if name == "play" else int(name.removeprefix("play-f"))
            on_stage(f"shard {name}")
            _shard(catalogs / "play", data / "shards" / name, "play", test_envs=(), val=PLAY_VAL,
                   fraction=percent / 100)
        else:
            sources = [videos / task] + ([videos / name] if name.endswith("-2x") else [])
            missing = [s for s in sources if not s.is_dir()]
            if missing:
                log.warning("%s: no such folder; the arms needing shard set %s are n/a", missing[0], name)
                continue
            on_stage(f"ingest {name}")
            for source in sources:
                _ingest(source, catalogs / name, task, bench)
            on_stage(f"shard {name}")
            _shard(catalogs / name, data / "shards" / name, task, test_envs=test_envs, val=bench.val)
        made[name] = data / "shards" / name
    return made


def split_envs(shards: Path) -> dict[str, set[str]]:
    """Split -> the environments of its samples, from ``index.parquet``."""
    index = shards / INDEX_FILE
    if not index.is_file():
        raise ValueError(f"{shards}: no {INDEX_FILE}; is it a shard set made by play shard?")
    table = pq.read_table(index, columns=["split", "env"]).to_pydict()
    envs: dict[str, set[str]] = {}
    for split, env in zip(table["split"], table["env"]):
        envs.setdefault(split, set()).add(env)
    return envs


def check_splits(shards: dict[str, Path]) -> None:
    """Refuse a task set with no test split, or whose test rooms are seen in play or in training demos."""
    play = shards.get("play")
    seen_play = set().union(*split_envs(play).values()) if play is not None else set()
    for name, folder in shards.items():
        if name in PLAY_SETS:
            continue
        envs = split_envs(folder)
        test = envs.get("test", set())
        if not test:
            raise ValueError(f"{folder}: shard set {name!r} has no test split; make it with "
                             "play shard --test-envs ENV,... (environments unseen in play and training)")
        for where, seen in (("the play data", seen_play), ("its own train/val split", envs.get("train", set())
                                                                | envs.get("val", set()))):
            if test & seen:
                raise ValueError(f"{folder}: test environments {', '.join(sorted(test & seen))} of {name!r} also "
                                 f"appear in {where}; the test must be in unseen environments")


def _existing(shards: Path, sets: set[str]) -> dict[str, Path]:
    found = {n: shards / n for n in SHARD_SETS if n in sets and (shards / n / MANIFEST_FILE).is_file()}
    if not found:
        raise ValueError(f"{shards}: no shard set named {', '.join(sorted(sets))} (folders with {MANIFEST_FILE})")
    return found


def data_source(config) -> dict:
    """What the data folder is made from; an experiment folder holds the data of one source only."""
    if config.shards is not None:
        return {"shards": str(config.shards)}
    if config.videos is not None:
        return {"videos": str(config.videos), "test_envs": list(config.test_envs), "fps": config.benchmark.fps,
                "size": config.benchmark.size, "val": config.benchmark.val}
    return {"synthetic": asdict(config.benchmark)}


def _claim_folder(data: Path, source: dict) -> None:
    marker = data / SOURCE_FILE
    if marker.exists():
        held = json.loads(marker.read_text())
        if held != json.loads(json.dumps(source)):
            raise ValueError(f"{data} holds the data of another source or preset ({held}); "
                             "use another --out for this experiment")
        return
    data.mkdir(parents=True, exist_ok=True)
    write_json_atomic(marker, source)


def prepare_data(config, data: Path, sets: set[str], on_stage: Callable[[str], None] = lambda s: None) -> Data:
    """The shard sets ``sets`` for ``config`` (an ExperimentConfig), built or found, with the splits checked."""
    bench = config.benchmark
    _claim_folder(data, data_source(config))
    if config.shards is not None:
        shards, videos, synthetic = _existing(config.shards, sets), None, False
    else:
        synthetic = config.videos is None
        videos = data / "videos" if synthetic else config.videos
        if synthetic:
            synthesize(bench, videos, on_stage)
        test_envs = bench.test_envs if synthetic else config.test_envs
        shards = build_from_videos(videos, data, bench, test_envs, sets, on_stage)
    check_splits(shards)
    return Data(shards, videos, synthetic)
