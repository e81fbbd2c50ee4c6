"""The one configuration record of ``play shard``, checked before any work starts."""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass
from pathlib import Path

_UNITS = {"": 1, "B": 1, "KB": 10**3, "MB": 10**6, "GB": 10**9, "KIB": 2**10, "MIB": 2**20, "GIB": 2**30}


def parse_bytes(text: str | int) -> int:
    """'256MB' -> 256_000_000 (also KB, GB, KiB, MiB, GiB, or a plain number of bytes)."""
    if isinstance(text, int):
        return text
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([A-Za-z]*)\s*", str(text))
    if not m or m.group(2).upper() not in _UNITS:
        raise ValueError(f"--shard-size {text!r} must look like 256MB, 1GB or 500000000")
    return int(float(m.group(1)) * _UNITS[m.group(2).upper()])


@dataclass(frozen=True)
class ShardConfig:
    """Options of ``play shard``; the CLI flags have the same names.

    ``fraction`` selects that share of the *train* split's frames by contiguous
    segments of ``segment_frames``; val and test are always whole, so ablations
    over the amount of play are evaluated on the same data.
    """

    catalog: Path = Path("catalog")
    out: Path = Path("shards")
    fraction: float = 1.0
    offset: int = 3
    val: float = 0.1
    test: float = 0.0
    test_envs: tuple[str, ...] = ()
    task: str = "play"
    seed: int = 0
    segment_frames: int = 64
    shard_size: int = 256_000_000
    license: str = "unspecified"
    overwrite: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "catalog", Path(self.catalog))
        object.__setattr__(self, "out", Path(self.out))
        object.__setattr__(self, "test_envs", tuple(self.test_envs))
        object.__setattr__(self, "shard_size", parse_bytes(self.shard_size))
        if not (0 < self.fraction <= 1):
            raise ValueError(f"--fraction must be in (0, 1], got {self.fraction}")
        if self.offset < 1:
            raise ValueError(f"--offset must be at least 1 frame, got {self.offset}")
        if not (0 <= self.val < 1 and 0 <= self.test < 1 and self.val + self.test < 1):
            raise ValueError(f"--val {self.val} and --test {self.test} must be in [0, 1) and sum below 1")
        if self.test_envs and self.test:
            raise ValueError("give either --test (a share of recordings) or --test-envs (whole environments), not both")
        if self.segment_frames < 1:
            raise ValueError(f"--segment-frames must be at least 1, got {self.segment_frames}")
        if self.shard_size < 1_000_000:
            raise ValueError(f"--shard-size must be at least 1MB, got {self.shard_size} bytes")
        if not self.task:
            raise ValueError("--task needs a name, e.g. play or push")

    def to_json_dict(self) -> dict:
        d = asdict(self)
        d["catalog"], d["out"], d["test_envs"] = str(self.catalog), str(self.out), list(self.test_envs)
        return d
