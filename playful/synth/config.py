"""The one configuration record of ``play synth``, checked before any work starts."""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from fractions import Fraction
from pathlib import Path

KINDS = ("play", "push", "stack")
CODECS = {"h264": "libx264", "hevc": "libx265"}
DEFAULT_ENVS = ("kitchen", "office", "garage", "lounge")


@dataclass(frozen=True)
class SynthConfig:
    """Options of ``play synth``; the CLI flags have the same names.

    ``env`` holds one or more environment names; recordings cycle through them.
    ``seconds`` is the length of a play recording; a push or stack demonstration
    lasts as long as its task needs, with ``seconds`` as the upper bound.
    """

    out: Path
    kind: str = "play"
    recordings: int = 4
    seconds: float = 20.0
    fps: float = 10.0
    size: tuple[int, int] = (320, 240)
    codec: str = "h264"
    env: tuple[str, ...] = DEFAULT_ENVS
    seed: int = 0
    chapter_seconds: float | None = None
    fisheye: bool = False
    hfov: float = 90.0
    imu_rate: float = 200.0
    first_number: int = 1
    workers: int = 0  # 0: one per core, at most one per recording
    overwrite: bool = False
    meta: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "out", Path(self.out))
        object.__setattr__(self, "env", tuple(self.env))
        object.__setattr__(self, "size", tuple(int(v) for v in self.size))
        if self.kind not in KINDS:
            raise ValueError(f"--kind {self.kind!r} is not valid; choose one of {', '.join(KINDS)}")
        if self.codec not in CODECS:
            raise ValueError(f"--codec {self.codec!r} is not valid; choose one of {', '.join(CODECS)}")
        if self.recordings < 1:
            raise ValueError(f"--recordings must be at least 1, got {self.recordings}")
        if not self.seconds > 0:
            raise ValueError(f"--seconds must be positive, got {self.seconds}")
        if not (0 < self.fps <= 240):
            raise ValueError(f"--fps must be in (0, 240] frames per second, got {self.fps}")
        if not (0 < self.imu_rate <= 2000) or self.imu_rate < self.fps:
            raise ValueError(f"--imu-rate must be in [--fps ({self.fps}), 2000] Hz, got {self.imu_rate}")
        self._check_size()
        if not self.env or any(not e or "/" in e or e.startswith(".") for e in self.env):
            raise ValueError(f"--env needs one or more folder-safe names, got {','.join(self.env)!r}")
        if self.chapter_seconds is not None and not self.chapter_seconds > 0:
            raise ValueError(f"--chapter-seconds must be positive, got {self.chapter_seconds}")
        if not (30.0 <= self.hfov <= 170.0):
            raise ValueError(f"--hfov must be in [30, 170] degrees, got {self.hfov}")
        if not self.fisheye and self.hfov >= 150.0:
            raise ValueError(f"--hfov {self.hfov} needs --fisheye: a pinhole camera cannot see 150 degrees or more")
        if not (1 <= self.first_number and self.first_number + self.recordings - 1 <= 9999):
            raise ValueError(f"recording numbers {self.first_number}..{self.first_number + self.recordings - 1} "
                             "must stay within 0001..9999 (GoPro naming)")
        if self.workers < 0:
            raise ValueError(f"--workers must be 0 (auto) or positive, got {self.workers}")

    def _check_size(self) -> None:
        if len(self.size) != 2:
            raise ValueError(f"--size must be WxH, got {self.size}")
        w, h = self.size
        if w < 32 or h < 32 or w > 4096 or h > 4096:
            raise ValueError(f"--size {w}x{h} is out of range; each side must be 32..4096 pixels")
        if w % 2 or h % 2:
            # yuv420p, which both encoders and all players need, halves the chroma planes.
            raise ValueError(f"--size {w}x{h}: {self.codec} with yuv420p needs even width and height")

    @property
    def frame_rate(self) -> Fraction:
        """The exact rational frame rate: NTSC rates snap to N*1000/1001 (29.97 -> 30000/1001)."""
        rate = Fraction(self.fps).limit_denominator(1001)
        ntsc = Fraction(round(self.fps * 1.001) * 1000, 1001)
        if rate.denominator != 1 and abs(float(ntsc) - self.fps) < 0.005:
            return ntsc
        return rate

    @property
    def worker_count(self) -> int:
        n = self.workers or (os.cpu_count() or 1)
        return max(1, min(n, self.recordings))

    def to_json_dict(self) -> dict:
        d = asdict(self)
        d["out"] = str(self.out)
        d["env"] = list(self.env)
        d["size"] = list(self.size)
        d.pop("meta")
        return d


def parse_size(text: str) -> tuple[int, int]:
    """'320x240' -> (320, 240), with an error that shows the expected form."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ValueError(f"size {text!r} must look like WIDTHxHEIGHT, e.g. 320x240")
    return int(parts[0]), int(parts[1])
