"""The one configuration record of ``play ingest``, checked before any work starts."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

from playful.ingest.actions import ACTION_NORMS
from playful.ingest.catalog import FORMAT_VERSION
from playful.ingest.poses import POSE_SOURCES
from playful.ingest.vo.mask import DEFAULT_MASK, parse_mask

POSE_CHOICES = tuple(POSE_SOURCES)
NORM_CHOICES = tuple(ACTION_NORMS)


@dataclass(frozen=True)
class IngestConfig:
    """Options of ``play ingest``; the CLI flags have the same names.

    ``fps``, ``size``, ``jpeg_quality`` and ``action_norm`` hold for the whole
    catalog (``catalog.json``); ``poses``, ``task`` and ``env`` may differ
    between runs into one catalog (e.g. play videos, then push demonstrations).
    """

    videos: Path
    out: Path = Path("catalog")
    fps: float = 5.0
    size: int = 256
    poses: str = "auto"
    action_norm: str = "run-max"
    task: str = "play"
    env: str | None = None
    workers: int = 0  # 0: one per core, at most one per recording
    overwrite: bool = False
    jpeg_quality: int = 90
    skip_nonref: bool = True  # skip decoding B-frames that are never kept (same output)
    decode_threads: int = 0  # per worker; 0: cores / workers
    calib: Path | None = None  # camera calibration JSON for VO (OpenCV or gyroflow); see calibration.py
    mask: tuple[float, float, float, float] | str | None = DEFAULT_MASK  # VO grabber mask x0,y0,x1,y1; None: off
    vo_fps: float | None = None  # highest VO tracking rate (capped by the source's); None: the feeder's default
    vo_size: int = 240  # short side of the VO tracking image, pixels
    vo_imu: bool = True  # VO takes rotations from CORI/GYRO when the video has them
    wait: bool = True  # another ingest writes the catalog: wait for it; False: CatalogBusy, naming its pid

    def __post_init__(self) -> None:
        object.__setattr__(self, "videos", Path(self.videos))
        object.__setattr__(self, "out", Path(self.out))
        if not (0 < self.fps <= 240):
            raise ValueError(f"--fps must be in (0, 240] frames per second, got {self.fps}")
        if not (16 <= self.size <= 4096):
            raise ValueError(f"--size must be 16..4096 pixels (short side), got {self.size}")
        if self.poses not in POSE_CHOICES:
            raise ValueError(f"--poses {self.poses!r} is not valid; choose one of {', '.join(POSE_CHOICES)}")
        if self.action_norm not in NORM_CHOICES:
            raise ValueError(f"--action-norm {self.action_norm!r} is not valid; "
                             f"choose one of {', '.join(NORM_CHOICES)}")
        if not self.task or "/" in self.task:
            raise ValueError(f"--task needs a plain name, got {self.task!r}")
        if self.env is not None and (not self.env or "/" in self.env):
            raise ValueError(f"--env needs a plain name, got {self.env!r}")
        if not (1 <= self.jpeg_quality <= 100):
            raise ValueError(f"--jpeg-quality must be 1..100, got {self.jpeg_quality}")
        if self.decode_threads < 0:
            raise ValueError(f"--decode-threads must be 0 (auto) or positive, got {self.decode_threads}")
        if self.workers < 0:
            raise ValueError(f"--workers must be 0 (auto) or positive, got {self.workers}")
        object.__setattr__(self, "mask", parse_mask(self.mask))
        if self.calib is not None:
            object.__setattr__(self, "calib", Path(self.calib))
            if not self.calib.is_file():
                raise ValueError(f"--calib {self.calib}: no such file")
        if self.vo_fps is not None and not (0 < self.vo_fps <= 240):
            raise ValueError(f"--vo-fps must be in (0, 240] frames per second, got {self.vo_fps}")
        if not (64 <= self.vo_size <= 2160):
            raise ValueError(f"--vo-size must be 64..2160 pixels (short side), got {self.vo_size}")

    def catalog_settings(self) -> dict:
        """What every recording of one catalog must share."""
        return {"format_version": FORMAT_VERSION, "fps": float(self.fps), "size": self.size,
                "jpeg_quality": self.jpeg_quality, "action_norm": self.action_norm}

    def recording_settings(self, env: str, task: str) -> dict:
        """What made one recording's rows; a change re-ingests it."""
        settings = self.catalog_settings() | {"poses": self.poses, "env": env, "task": task}
        if self.poses in ("vo", "auto"):
            settings["vo"] = {"calib": None if self.calib is None else str(self.calib),
                              "mask": None if self.mask is None else list(self.mask),
                              "fps": None if self.vo_fps is None else float(self.vo_fps),
                              "size": self.vo_size, "imu": self.vo_imu}
        return settings

    def to_json_dict(self) -> dict:
        d = asdict(self)
        d["videos"], d["out"] = str(self.videos), str(self.out)
        d["calib"] = None if self.calib is None else str(self.calib)
        d["mask"] = None if self.mask is None else list(self.mask)
        return d


def settings_fingerprint(settings: dict) -> str:
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]
