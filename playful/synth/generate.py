"""``play synth``'s API: plan the recordings, make them in worker processes, write ``synth.json``.

Usage::

    from playful.synth import SynthConfig, synth
    summary = synth(SynthConfig(out="videos/play", kind="play", recordings=8, seconds=30))
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

from playful import __version__
from playful.synth.config import SynthConfig
from playful.synth.recording import RecordingPlan, RecordingResult, make_recording, write_text_atomic

log = logging.getLogger(__name__)
MANIFEST = "synth.json"


@dataclass(frozen=True)
class SynthSummary:
    out: Path
    recordings: tuple[RecordingResult, ...]
    seconds: float  # wall time

    @property
    def frames(self) -> int:
        return sum(r.frames for r in self.recordings)

    @property
    def frames_per_second(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0


def plan_recordings(config: SynthConfig) -> list[RecordingPlan]:
    """Recording numbers count up from ``first_number``; environments cycle."""
    return [RecordingPlan(config.first_number + i, config.env[i % len(config.env)])
            for i in range(config.recordings)]


def prepare_output(config: SynthConfig) -> None:
    """Fail before any work if OUT is unusable or holds a different synth run."""
    out = config.out
    if out.exists() and not out.is_dir():
        raise ValueError(f"OUT {out} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".playful-write-probe"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise ValueError(f"OUT {out} is not writable: {err.strerror or err}") from err
    manifest = out / MANIFEST
    if manifest.exists() and not config.overwrite:
        try:
            previous = json.loads(manifest.read_text()).get("config", {})
        except (OSError, ValueError) as err:
            raise ValueError(f"{manifest} is unreadable ({err}); pass --overwrite to replace it") from err
        if previous != config.to_json_dict():
            raise ValueError(f"{out} already holds a synth run with other options; "
                             "choose another OUT or pass --overwrite")


def synth(config: SynthConfig, on_recording: Callable[[RecordingResult], None] | None = None) -> SynthSummary:
    """Make every recording of ``config``; ``on_recording`` is called as each one finishes."""
    prepare_output(config)
    start = time.perf_counter()
    results = []
    for result in run_plans(plan_recordings(config), config):
        results.append(result)
        if on_recording is not None:
            on_recording(result)
    results.sort(key=lambda r: r.number)
    summary = SynthSummary(config.out, tuple(results), time.perf_counter() - start)
    write_manifest(config, summary)
    return summary


def run_plans(plans: list[RecordingPlan], config: SynthConfig) -> Iterator[RecordingResult]:
    workers = config.worker_count
    if workers == 1:
        limit_threads()
        yield from (make_recording(p, config) for p in plans)
        return
    # spawn, not fork: workers start clean of any threads or state in the parent.
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(workers, initializer=limit_threads) as pool:
        yield from pool.imap_unordered(_make_recording_star, [(p, config) for p in plans])


def _make_recording_star(args: tuple[RecordingPlan, SynthConfig]) -> RecordingResult:
    return make_recording(*args)


def limit_threads() -> None:
    """One OpenCV thread per worker: the parallelism is one process per recording."""
    import cv2

    cv2.setNumThreads(1)


def write_manifest(config: SynthConfig, summary: SynthSummary) -> None:
    """Written last: its presence marks a complete run."""
    record = {
        "format": "playful-synth",
        "format_version": 1,
        "software": f"playful {__version__}",
        "config": config.to_json_dict(),
        "frames": summary.frames,
        "recordings": [asdict(r) | {"files": list(r.files)} for r in summary.recordings],
    }
    write_text_atomic(config.out / MANIFEST, json.dumps(record, indent=2) + "\n")
