"""``play ingest``'s API: discover recordings, skip the finished ones, ingest the rest in worker processes.

Usage::

    from playful.ingest import IngestConfig, ingest
    summary = ingest(IngestConfig(videos="videos/play", out="catalog", fps=5, size=256))
    print(summary.ok, summary.failed)

Only one ingest writes a catalog at a time: ``ingest`` holds the catalog's lock
(``lock.py``) from planning to the last row; a second one waits, or with
``wait=False`` raises CatalogBusy. Workers die with the main process, however it
dies, so a killed run leaves only temporary files, which the next run removes.

Reader (``decode``), stages (``pipeline``) and writer (``catalog``) live in their
own modules; this one only distributes recordings over processes and keeps the
catalog consistent across runs (``catalog.json``, ``state/``, ``recordings.parquet``).
"""

from __future__ import annotations

import ctypes
import json
import logging
import multiprocessing
import os
import queue as queue_module
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
from pathlib import Path

from playful.atomic import write_json_atomic
from playful.ingest import catalog as cat
from playful.ingest.config import IngestConfig, settings_fingerprint
from playful.ingest.decode import probe
from playful.ingest.discover import VIDEO_SUFFIXES, Recording, discover
from playful.ingest.lock import catalog_lock
from playful.ingest.pipeline import base_row, ingest_recording
from playful.ingest.poses import POSE_SOURCES

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class IngestPlan:
    config: IngestConfig
    todo: tuple[Recording, ...]
    skipped: tuple[Recording, ...]  # already in the catalog with the same settings
    estimated_frames: int  # of ``todo``, from the containers' durations


@dataclass(frozen=True)
class IngestSummary:
    out: object
    rows: tuple[cat.RecordingRow, ...]  # this run's recordings (todo only)
    skipped: int
    seconds: float

    @property
    def ok(self) -> int:
        return sum(r.ok for r in self.rows)

    @property
    def failed(self) -> tuple[cat.RecordingRow, ...]:
        return tuple(r for r in self.rows if not r.ok)

    @property
    def frames(self) -> int:
        return sum(r.frames_kept or 0 for r in self.rows)


def find_recordings(config: IngestConfig) -> list[Recording]:
    """The recordings under ``config.videos`` (see ``no_videos_message`` when there are none)."""
    if not config.videos.exists():
        raise ValueError(f"{config.videos} does not exist; give a folder of videos (or one video file)")
    return discover(config.videos, env=config.env, task=config.task)


def no_videos_message(videos: Path) -> str:
    return (f"no videos found in {videos} (looked for {', '.join(VIDEO_SUFFIXES)} in any letter case, "
            "in subfolders too; hidden files and folders are skipped)")


@contextmanager
def writing(config: IngestConfig, on_wait: Callable[[int | None], None] | None = None) -> Iterator[None]:
    """Hold ``config.out``'s write lock (making the folder) for the ``with`` block.

    Another ingest holding it: ``on_wait(pid)`` is told and this one waits, or with
    ``config.wait`` False raises CatalogBusy (a ValueError) naming that pid.
    """
    out = config.out
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")
    with ExitStack() as stack:
        try:
            out.mkdir(parents=True, exist_ok=True)
            stack.enter_context(catalog_lock(out, wait=config.wait, on_wait=on_wait))
        except OSError as err:
            raise ValueError(f"--out {out} is not writable: {err.strerror or err}") from err
        yield


def plan_ingest(config: IngestConfig, recordings: Sequence[Recording] | None = None) -> IngestPlan:
    """Check the inputs and the catalog, then sort recordings into to-do and done. No decoding.

    Call it, and ``run_plan``, inside ``writing(config)``; ``recordings`` are
    ``find_recordings(config)``'s, found again when not given.
    """
    if recordings is None:
        recordings = find_recordings(config)
    if config.poses == "vo":
        POSE_SOURCES["vo"](())  # says it is not available yet, before any work
    prepare_catalog(config)
    removed = prune_stale_errors(config, recordings)
    if removed:
        log.info("removed %d error rows of files that changed or are gone", removed)
    todo, skipped = [], []
    for rec in recordings:
        (skipped if is_done(config, rec) else todo).append(rec)
    return IngestPlan(config, tuple(todo), tuple(skipped), sum(estimate_frames(r, config) for r in todo))


def prepare_catalog(config: IngestConfig) -> None:
    """Create or check ``catalog.json``; refuse other catalog-wide settings unless ``overwrite``."""
    out = config.out
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")
    meta_path = out / cat.CATALOG_JSON
    wanted = {"format": cat.FORMAT} | config.catalog_settings()
    if meta_path.exists():
        try:
            found = json.loads(meta_path.read_text())
            if not isinstance(found, dict):
                raise ValueError("it is not a JSON object")
        except ValueError as err:
            if not config.overwrite:
                raise ValueError(f"{meta_path} is not valid JSON ({err}); pass --overwrite to start afresh") from err
            found = None  # rebuilt below, like a catalog made with other settings
        if found != wanted:
            if not config.overwrite:
                raise ValueError(other_catalog_message(out, found, wanted))
            for name in (cat.FRAMES_DIR, cat.STATE_DIR):
                shutil.rmtree(out / name, ignore_errors=True)
            (out / cat.RECORDINGS_FILE).unlink(missing_ok=True)
    try:
        out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(meta_path, wanted)
    except OSError as err:
        raise ValueError(f"--out {out} is not writable: {err.strerror or err}") from err
    removed = cat.remove_partials(out)
    if removed:
        log.info("removed %d temporary files left by an interrupted run", removed)


def other_catalog_message(out: Path, found: dict, wanted: dict) -> str:
    """Why ``catalog.json`` ``found`` refuses this run, and the fix. Another format version is never
    written into: its recordings would keep the older version's frames under the newer name."""
    version = found.get("format_version")
    if found.get("format") == cat.FORMAT and version != cat.FORMAT_VERSION:
        readers = " (play shard and play inspect read it as it is)" if version in cat.READ_VERSIONS else ""
        return (f"catalog {out} is format version {version!r}{readers}; this playful writes version "
                f"{cat.FORMAT_VERSION}: pass --overwrite to re-ingest it as version {cat.FORMAT_VERSION}, "
                "or choose another --out")
    diff = {k: found.get(k) for k in wanted if found.get(k) != wanted[k]}
    return f"catalog {out} was made with other settings {diff}; choose another --out or pass --overwrite to rebuild it"


def prune_stale_errors(config: IngestConfig, recordings: Sequence[Recording]) -> int:
    """Delete the error rows that no longer describe a file; returns how many.

    An id follows a file's bytes (or, unreadable, its path), so a fixed or replaced
    file comes back under a new id. An error row that is not among ``recordings``
    but names a file under ``config.videos`` that is gone, or that now belongs to
    another recording, is stale. Error rows of files outside the folder stay.
    """
    ids = {r.id for r in recordings}
    seen = {p for r in recordings for p in r.paths}
    root = config.videos.absolute()
    removed = 0
    for path in sorted((config.out / cat.STATE_DIR).glob("*.json")):
        if path.stem in ids:
            continue  # re-ingested or kept: its own state file
        try:
            row = cat.read_state(path)
            files = [Path(f) for f in row.source_files]
        except (ValueError, TypeError):
            continue
        if row.ok:
            continue
        if any((f == root or root in f.parents) and (f in seen or not os.path.lexists(f)) for f in files):
            path.unlink(missing_ok=True)
            removed += 1
    return removed


def is_done(config: IngestConfig, rec: Recording) -> bool:
    """Already in the catalog with the same settings. The id is content-derived, so a
    moved or renamed file still counts as done: its row then learns the new paths."""
    if config.overwrite:
        return False
    try:
        row = cat.read_state(cat.state_path(config.out, rec.id))
        settings = json.loads(row.settings)
    except (ValueError, TypeError):
        return False
    wanted = settings_fingerprint(config.recording_settings(rec.env, rec.task))
    done = (row.ok and isinstance(settings, dict) and settings.get("fingerprint") == wanted
            and cat.frames_path(config.out, rec.id).exists())
    paths = tuple(str(p) for p in rec.paths)
    if done and row.source_files != paths:
        cat.write_state(config.out, replace(row, source_files=paths, name=rec.name))
    return done


def estimate_frames(rec: Recording, config: IngestConfig) -> int:
    try:
        return int(probe(rec.paths).duration * config.fps) + 1
    except Exception:  # noqa: BLE001 - a bad file gets its error row later; it estimates as 0
        return 0


def run_plan(plan: IngestPlan, on_frames: Callable[[int], None] | None = None,
             on_recording: Callable[[cat.RecordingRow], None] | None = None) -> IngestSummary:
    start = time.perf_counter()
    rows = []
    for row in _rows(plan, on_frames):
        rows.append(row)
        if on_recording is not None:
            on_recording(row)
    cat.write_recordings(plan.config.out, cat.read_state_rows(plan.config.out))
    return IngestSummary(plan.config.out, tuple(rows), len(plan.skipped), time.perf_counter() - start)


def ingest(config: IngestConfig, on_frames: Callable[[int], None] | None = None,
           on_recording: Callable[[cat.RecordingRow], None] | None = None,
           on_wait: Callable[[int | None], None] | None = None) -> IngestSummary:
    """Find, lock, plan and run; ``on_frames(n)`` is told of kept frames, ``on_recording(row)`` of each
    finished recording, ``on_wait(pid)`` that another ingest holds the catalog. No videos: an empty
    summary (and a warning), the catalog untouched."""
    recordings = find_recordings(config)
    if not recordings:
        log.warning("%s", no_videos_message(config.videos))
        return IngestSummary(config.out, (), 0, 0.0)
    with writing(config, on_wait):
        return run_plan(plan_ingest(config, recordings), on_frames, on_recording)


def worker_count(config: IngestConfig, jobs: int) -> int:
    return max(1, min(config.workers or (os.cpu_count() or 1), jobs))


def with_decode_threads(config: IngestConfig, workers: int) -> IngestConfig:
    """Share the cores among workers (FFmpeg would give each worker all of them)."""
    if config.decode_threads or workers == 1:
        return config
    return replace(config, decode_threads=max(1, (os.cpu_count() or 1) // workers))


def _rows(plan: IngestPlan, on_frames):
    if not plan.todo:
        return
    workers = worker_count(plan.config, len(plan.todo))
    plan = replace(plan, config=with_decode_threads(plan.config, workers))
    if workers == 1:
        for rec in plan.todo:
            yield ingest_recording(rec, plan.config, on_frames)
        return
    yield from _rows_parallel(plan, on_frames)


_progress_queue = None  # set in each worker by _init_worker
PR_SET_PDEATHSIG = 1  # linux/prctl.h
PARENT_POLL = 0.5  # s between the watchdog's looks at the parent, where there is no parent-death signal


def _init_worker(progress_queue, parent: int) -> None:
    global _progress_queue
    die_with_parent(parent)
    _progress_queue = progress_queue
    import cv2

    cv2.setNumThreads(1)  # parallelism comes from processes; decode threads stay with PyAV


def die_with_parent(parent: int) -> None:
    """End this worker as soon as process ``parent`` ends, by whatever signal.

    Linux: the kernel's parent-death signal (SIGKILL, so no half-finished file is
    renamed into place). Elsewhere a daemon thread watches the parent's pid.
    """
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0:
                if os.getppid() != parent:  # it died before the prctl took hold
                    os._exit(1)
                return
        except (OSError, AttributeError):
            pass
    threading.Thread(target=_watch_parent, args=(parent,), name="watch-parent", daemon=True).start()


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(PARENT_POLL)
    os._exit(1)


def _report(n: int) -> None:
    _progress_queue.put(n)


def _work(rec: Recording, config: IngestConfig) -> cat.RecordingRow:
    return ingest_recording(rec, config, _report)


def _rows_parallel(plan: IngestPlan, on_frames):
    ctx = multiprocessing.get_context("spawn")  # clean workers, no inherited threads or handles
    progress = ctx.Queue()
    pending = list(plan.todo)
    while pending:
        workers = worker_count(plan.config, len(pending))
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                                 initargs=(progress, os.getpid())) as pool:
            futures = {pool.submit(_work, rec, plan.config): rec for rec in pending}
            pending = []
            while futures:
                _drain(progress, on_frames)
                for fut in [f for f in futures if f.done()]:
                    rec = futures.pop(fut)
                    try:
                        yield fut.result()
                    except BrokenProcessPool:
                        pending.append(rec)
                time.sleep(0.02)
        _drain(progress, on_frames)
        if pending:
            yield from _after_crash(pending, plan.config)
            pending = []


def _after_crash(recs: list[Recording], config: IngestConfig):
    """A worker died (a decoder crash): retry each survivor alone, so only the culprit fails."""
    ctx = multiprocessing.get_context("spawn")
    for rec in recs:
        try:
            with ProcessPoolExecutor(1, mp_context=ctx, initializer=_init_worker,
                                     initargs=(ctx.Queue(), os.getpid())) as pool:
                yield pool.submit(_work, rec, config).result()
        except BrokenProcessPool:
            row = replace(base_row(rec, config), error=f"{rec.paths[0]}: the decoder crashed on this file")
            cat.write_state(config.out, row)
            yield row


def _drain(progress, on_frames) -> None:
    while True:
        try:
            n = progress.get_nowait()
        except queue_module.Empty:
            return
        if on_frames is not None:
            on_frames(n)
