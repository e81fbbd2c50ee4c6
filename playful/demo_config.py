"""What ``play demo`` is given and what it gives back: its options, its world and its result record.

``demo.py`` runs the stages and ``demo_report.py`` writes the report; both read these, and
neither imports the other's module back.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["DemoConfig", "DemoResult", "METHODS", "PLAY_ENVS", "TEST_ENV", "TRAIN_ENVS"]

PLAY_ENVS = ("kitchen", "office", "garage", "lounge", "lab", "studio")
TRAIN_ENVS = ("kitchen", "office", "garage", "lounge")
TEST_ENV = "workshop"  # in no play recording and no training demonstration
# Table column -> (pretraining objective or None, BC --init)
METHODS = {"BC": (None, "scratch"), "PLAY": ("temporal-byol", "pretrain"),
           "instance-BYOL": ("instance-byol", "pretrain"), "AE": ("ae", "pretrain"), "VAE": ("vae", "pretrain")}


@dataclass(frozen=True)
class DemoConfig:
    """Options of ``play demo``; the CLI flags have the same names."""

    out: Path = Path("demo")
    methods: tuple[str, ...] = ("BC", "PLAY", "instance-BYOL")
    play_recordings: int = 6
    play_seconds: float = 40.0
    push_demos: int = 30
    test_demos: int = 12
    image_size: int = 64
    batch_size: int = 32
    pretrain_steps: int = 500
    bc_steps: int = 400
    workers: int = -1
    seed: int = 0
    overwrite: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "out", Path(self.out))
        object.__setattr__(self, "methods", tuple(self.methods))
        bad = [m for m in self.methods if m not in METHODS]
        if bad or "BC" not in self.methods:
            raise ValueError(f"--methods {','.join(self.methods)!r}: choose from {', '.join(METHODS)}, BC included")
        for name in ("play_recordings", "push_demos", "test_demos", "pretrain_steps", "bc_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(self, name)}")


@dataclass
class DemoResult:
    """The push table (method -> test MSE), each method's eval record, stage times and the report's path."""

    out: str
    table: dict[str, dict[str, float | None]]
    evals: dict[str, dict]
    stage_seconds: dict[str, float] = field(default_factory=dict)
    report: str = ""
