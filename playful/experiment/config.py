"""The configuration of ``play experiment``: presets (budget and benchmark), arms, seeds, data.

A preset fixes the training budget and the size of the synthetic benchmark; options
given explicitly override it. Every number here is the one source of its default.

* ``paper``: the paper's budget (224 px, 4,500 pretraining and 1,000 BC steps, batch
  64) on a benchmark of its size (about 30,000 play frames from 19 places); for a GPU.
* ``cpu``: Table 1's main arms and BC-OTHER, both tasks, 3 seeds, in about 2 h on
  2 cores (the comment at ``PRESETS`` says why these steps).
* ``smoke``: every arm and ablation on a tiny world in a few minutes, for the tests.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from playful.experiment.arms import ABLATIONS, ARMS, MAIN_ARMS, TABLE_ARMS

__all__ = ["PRESETS", "TASKS", "BenchmarkConfig", "Budget", "ExperimentConfig", "Preset"]

TASKS = ("push", "stack")


@dataclass(frozen=True)
class Budget:
    """Training sizes shared by every arm: no arm gets more steps or a different optimiser than another."""

    image_size: int
    batch_size: int
    pretrain_steps: int
    bc_steps: int
    val_every: int  # BC's validation MSE, for its curve
    checkpoint_every: int


@dataclass(frozen=True)
class BenchmarkConfig:
    """The synthetic benchmark: play in many rooms, task demos in a few, tests in unseen rooms.

    Test rooms are in no play recording and no training demonstration, and their
    objects take the unseen rooms' colours. The demonstrations' frames are a
    twentieth or less of the play frames, as in the paper (30,000 against about 1,400).
    """

    play_envs: tuple[str, ...]
    train_envs: tuple[str, ...]  # a few of the play rooms, which also hold task demos
    test_envs: tuple[str, ...]
    play_recordings: int  # per play room
    play_seconds: float
    demos: int  # per task, in the training rooms (the 2x ablation adds as many again)
    test_demos: int  # per task, in the test rooms
    fps: float = 5.0  # kept frames per second (the paper's 30,000 frames of 110 minutes: 4.5)
    size: int = 96  # short side of the stored JPEGs
    val: float = 0.2  # share of the task demos held out for BC's validation curve
    seed: int = 0  # the world: rooms, paths, pixels; never varied with the training seed

    def __post_init__(self) -> None:
        overlap = set(self.test_envs) & (set(self.play_envs) | set(self.train_envs))
        if overlap:
            raise ValueError(f"benchmark test rooms {sorted(overlap)} also appear in play or training demos")
        if not set(self.train_envs) <= set(self.play_envs):
            raise ValueError(f"benchmark training rooms {sorted(set(self.train_envs) - set(self.play_envs))} "
                             "are not play rooms")


@dataclass(frozen=True)
class Preset:
    budget: Budget
    benchmark: BenchmarkConfig
    seeds: int
    arms: tuple[str, ...]
    ablations: tuple[str, ...] = ()


_BUILTIN = ("kitchen", "office", "garage", "lounge", "lab", "studio", "workshop", "hallway", "bedroom",
            "classroom")
_MORE = ("apartment", "attic", "basement", "cafe", "dorm", "gym", "loft", "porch", "atrium")
_UNSEEN = ("library", "playroom", "atelier", "pantry")

PRESETS: dict[str, Preset] = {
    "smoke": Preset(
        Budget(image_size=64, batch_size=8, pretrain_steps=6, bc_steps=6, val_every=3, checkpoint_every=3),
        BenchmarkConfig(play_envs=("kitchen", "office", "garage"), train_envs=("kitchen", "office"),
                        test_envs=("library",), play_recordings=1, play_seconds=14.0, demos=3, test_demos=2),
        seeds=2, arms=TABLE_ARMS, ablations=tuple(ABLATIONS)),
    # 64 px and batch 32 make a step cheap enough for 12 pretraining and 36 BC runs in about 2 h on 2 cores.
    # Measured (benchmarks/RESULTS.md): the pretraining losses show no downward trend after about 500 of
    # the 1,200 steps. BC's validation MSE (training rooms) still falls 1-8 % over the last fifth of 800
    # steps, while its test MSE in unseen rooms does not follow (stack's rose from 500 to 800 steps), so
    # more BC steps would spend the budget on fitting the training rooms.
    "cpu": Preset(
        Budget(image_size=64, batch_size=32, pretrain_steps=1200, bc_steps=800, val_every=25, checkpoint_every=200),
        BenchmarkConfig(play_envs=_BUILTIN[:9] + _MORE[:7], train_envs=_BUILTIN[:4], test_envs=_UNSEEN[:3],
                        play_recordings=2, play_seconds=100.0, demos=16, test_demos=12),
        seeds=3, arms=(*MAIN_ARMS, "BC-OTHER")),
    "paper": Preset(
        Budget(image_size=224, batch_size=64, pretrain_steps=4500, bc_steps=1000, val_every=50,
               checkpoint_every=500),
        BenchmarkConfig(play_envs=_BUILTIN + _MORE, train_envs=_BUILTIN[:5], test_envs=_UNSEEN,
                        play_recordings=2, play_seconds=160.0, demos=28, test_demos=20, size=256),
        seeds=3, arms=TABLE_ARMS, ablations=tuple(ABLATIONS)),
}


def _names(value, what: str, valid) -> tuple[str, ...]:
    names = tuple(v.strip() for v in (value.split(",") if isinstance(value, str) else value) if v.strip())
    bad = [n for n in names if n not in valid]
    if bad:
        raise ValueError(f"--{what} {','.join(bad)!r}: choose from {', '.join(valid)}")
    return names


@dataclass(frozen=True)
class ExperimentConfig:
    """Options of ``play experiment``; the CLI flags have the same names.

    ``arms``, ``ablations``, ``seeds`` and the budget fields left None take the preset's.
    Data: the preset's synthetic benchmark, unless ``videos`` (a folder with ``play/``,
    ``push/``, ``stack/`` and optionally ``push-2x/``, ``stack-2x/`` of videos, plus
    ``test_envs``) or ``shards`` (a folder of shard sets named as ``benchmark.SHARD_SETS``).
    """

    out: Path = Path("experiment")
    preset: str = "cpu"
    arms: tuple[str, ...] | None = None
    ablations: tuple[str, ...] | None = None
    tasks: tuple[str, ...] = TASKS
    seeds: int | None = None
    imagenet: Path | None = None  # a torchvision AlexNet state dict; the -I arms are n/a without it
    videos: Path | None = None
    shards: Path | None = None
    test_envs: tuple[str, ...] = ()
    image_size: int | None = None
    batch_size: int | None = None
    pretrain_steps: int | None = None
    bc_steps: int | None = None
    device: str = "auto"
    workers: int = -1
    command: str = field(default="", compare=False)  # the command line, for the report

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f"--preset {self.preset!r} is not valid; choose one of {', '.join(PRESETS)}")
        preset = PRESETS[self.preset]
        object.__setattr__(self, "out", Path(self.out))
        for name in ("imagenet", "videos", "shards"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, Path(getattr(self, name)))
        object.__setattr__(self, "arms", _names(preset.arms if self.arms is None else self.arms, "arms", ARMS))
        object.__setattr__(self, "ablations", _names(preset.ablations if self.ablations is None else self.ablations,
                                                     "ablations", ABLATIONS))
        object.__setattr__(self, "tasks", _names(self.tasks, "tasks", TASKS))
        object.__setattr__(self, "test_envs", _names(self.test_envs, "test-envs", _AnyName()))
        if self.seeds is None:
            object.__setattr__(self, "seeds", preset.seeds)
        self._check()

    def _check(self) -> None:
        if not self.tasks:
            raise ValueError("--tasks needs push, stack or both")
        if self.seeds < 1:
            raise ValueError(f"--seeds must be at least 1, got {self.seeds}")
        if self.videos is not None and self.shards is not None:
            raise ValueError("give --videos or --shards, not both")
        if self.videos is not None and not self.test_envs:
            raise ValueError("--videos needs --test-envs: the environments held out for the test")
        for name in ("image_size", "batch_size", "pretrain_steps", "bc_steps"):
            value = getattr(self, name)
            if value is not None and value < (2 if name == "batch_size" else 1):
                raise ValueError(f"--{name.replace('_', '-')} {value} is too small")

    @property
    def budget(self) -> Budget:
        base = PRESETS[self.preset].budget
        overrides = {k: getattr(self, k) for k in ("image_size", "batch_size", "pretrain_steps", "bc_steps")
                     if getattr(self, k) is not None}
        return replace(base, **overrides)

    @property
    def benchmark(self) -> BenchmarkConfig:
        return PRESETS[self.preset].benchmark

    def to_json_dict(self) -> dict:
        d = asdict(self)
        for name in ("out", "imagenet", "videos", "shards"):
            d[name] = None if d[name] is None else str(d[name])
        d["budget"] = asdict(self.budget)
        return d


class _AnyName:
    """Accepts any non-empty name (``--test-envs``): there is no fixed list of environments."""

    def __contains__(self, name: str) -> bool:
        return bool(name) and "/" not in name

    def __iter__(self):
        return iter(("any environment name",))
