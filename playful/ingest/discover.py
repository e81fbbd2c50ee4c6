"""Find the recordings under a folder: video files, GoPro chapters joined, content-derived ids.

GoPro splits a long recording into chapters of about 4 GB. Chapter names:

* new (HERO6+): ``GXccnnnn`` (HEVC) or ``GHccnnnn`` (H.264; also HERO5), ``cc`` =
  chapter 01, 02, ..., ``nnnn`` = recording number;
* old (HERO5 and earlier): ``GOPRnnnn`` is the first chapter, then ``GP01nnnn``,
  ``GP02nnnn``, ... .

Chapters join when they share folder, prefix (GX, GH or GOPR/GP) and number, in
chapter order. A gap in the chapter numbers splits the recording, so each
recording's timeline has no hole; a recording that does not start at the first
chapter is kept and logged. Other names are single-file recordings. Stems are
matched in any letter case, like the suffixes.

A recording's id is content-derived (see :func:`recording_id`), so moving or
renaming the folder keeps it. Byte-identical recordings in two places get the
same id; discovery keeps the first by relative path and logs both.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

__all__ = ["VIDEO_SUFFIXES", "Recording", "chapter_key", "discover", "recording_id"]

VIDEO_SUFFIXES = (".mp4", ".mov", ".m4v", ".mkv", ".avi")  # matched in any letter case
TEMP_SUFFIX = ".partial"  # our own half-written files (write to a temporary name, then rename)
ID_CHUNK = 1 << 20  # bytes hashed at each end of a chapter
ID_VERSION = b"playful-recording-id-v1\0"

_NEW_NAME = re.compile(r"(G[HX])(\d\d)(\d{4})", re.IGNORECASE)
_OLD_FIRST = re.compile(r"GOPR(\d{4})", re.IGNORECASE)
_OLD_LATER = re.compile(r"GP(\d\d)(\d{4})", re.IGNORECASE)


@dataclass(frozen=True)
class Recording:
    id: str  # stable, content-derived (recording_id)
    paths: tuple[Path, ...]  # chapters in order (one path for a normal video)
    env: str
    task: str
    name: str  # first chapter's stem, e.g. "GX010001", for messages


def chapter_key(stem: str) -> tuple[str, str, int] | None:
    """GoPro stem -> (series, number, chapter) with chapters counted from 1; None otherwise.

    ``GX020001`` -> ("GX", "0001", 2); ``GOPR0001`` -> ("GOPR", "0001", 1);
    ``GP010001`` -> ("GOPR", "0001", 2) (the old naming's first later chapter).
    """
    if m := _NEW_NAME.fullmatch(stem):
        chapter = int(m[2])
        return (m[1].upper(), m[3], chapter) if chapter >= 1 else None
    if m := _OLD_FIRST.fullmatch(stem):
        return ("GOPR", m[1], 1)
    if m := _OLD_LATER.fullmatch(stem):
        return ("GOPR", m[2], int(m[1]) + 1)
    return None


def discover(root: Path, *, env: str | None = None, task: str = "play") -> list[Recording]:
    """Every recording under ``root`` (a folder, searched recursively, or one video file).

    Hidden files and folders (names starting with '.') and ``*.partial`` files are
    skipped; folder symlinks are not followed. ``env`` defaults to the folder that
    holds the recording (``root``'s own name for files directly in it). The result
    is sorted by the first chapter's path relative to ``root``.
    """
    root = Path(root).absolute()
    if env is not None and not env.strip():
        raise ValueError(f"env {env!r} must be a non-empty name, or None to use folder names")
    if not task or not task.strip():
        raise ValueError(f"task {task!r} must be a non-empty name, e.g. 'play'")
    if root.is_file():
        if not is_video(root.name):
            raise ValueError(f"{root}: not a video file (suffixes {', '.join(VIDEO_SUFFIXES)})")
        groups = [[root]]  # exactly the file asked for, even if it is one chapter of several
    elif root.is_dir():
        groups = group_chapters(video_files(root))
    else:
        raise ValueError(f"{root}: no such file or folder")
    recordings = [_recording(g, env, task) for g in groups]
    return _drop_duplicates(recordings, root)


def is_video(name: str) -> bool:
    lower = name.lower()
    return (not name.startswith(".") and not lower.endswith(TEMP_SUFFIX)
            and lower.endswith(VIDEO_SUFFIXES))


def video_files(root: Path) -> list[Path]:
    """Video files under ``root``, hidden entries pruned, sorted by relative path."""
    found = []
    for folder, dirs, files in os.walk(root, onerror=_log_walk_error):
        dirs[:] = [d for d in dirs if not d.startswith(".")]  # prune: never descend
        found += [Path(folder, f) for f in files if is_video(f) and Path(folder, f).is_file()]
    return sorted(found, key=lambda p: p.relative_to(root).as_posix())


def _log_walk_error(err: OSError) -> None:
    log.warning("%s: cannot list folder: %s; skipped", err.filename, err.strerror or err)


def group_chapters(files: Sequence[Path]) -> list[list[Path]]:
    """Files -> recordings (lists of chapters in order); input order is kept for the first chapters."""
    series: dict[tuple, list[tuple[int, Path]]] = {}
    groups: list[list[Path]] = []
    for path in files:
        key = chapter_key(path.stem)
        if key is None:
            groups.append([path])
            continue
        series.setdefault((path.parent, key[0], key[1]), []).append((key[2], path))
    for chapters in series.values():
        groups += _split_runs(sorted(chapters, key=lambda c: (c[0], str(c[1]))))
    return groups


def _split_runs(chapters: list[tuple[int, Path]]) -> list[list[Path]]:
    """Contiguous chapter runs; a repeated chapter number starts its own recording."""
    runs: list[list[tuple[int, Path]]] = []
    for chapter, path in chapters:
        last = runs[-1][-1] if runs else None
        if last is not None and chapter == last[0]:
            log.warning("%s and %s: same GoPro chapter; kept as separate recordings",
                        last[1], path)
            runs.append([(chapter, path)])
        elif last is not None and chapter == last[0] + 1:
            runs[-1].append((chapter, path))
        else:
            if last is not None:
                log.warning("%s: chapters %d..%d are missing; a new recording starts here",
                            path, last[0] + 1, chapter - 1)
            runs.append([(chapter, path)])
    for run in runs:
        if run[0][0] != 1:
            log.warning("%s: chapter %d without chapter 1; kept as its own recording",
                        run[0][1], run[0][0])
    return [[p for _, p in run] for run in runs]


def _recording(paths: list[Path], env: str | None, task: str) -> Recording:
    first = paths[0]
    return Recording(recording_id(paths), tuple(paths), env or first.parent.name, task, first.stem)


def _drop_duplicates(recordings: list[Recording], root: Path) -> list[Recording]:
    """Sorted by relative path; of recordings with the same id only the first is kept."""
    def rel(r: Recording) -> str:
        return r.paths[0].relative_to(root).as_posix() if r.paths[0] != root else r.paths[0].name

    kept: dict[str, Recording] = {}
    for r in sorted(recordings, key=rel):
        if r.id in kept:
            log.warning("%s has the same content as %s (id %s); skipped", r.paths[0],
                        kept[r.id].paths[0], r.id)
            continue
        kept[r.id] = r
    return list(kept.values())


def recording_id(paths: Sequence[Path]) -> str:
    """16 hex chars of sha256 over each chapter, in order: its size and its first and last MiB.

    Content-derived, so moving or renaming keeps the id; a change of size or of a
    byte in either end MiB changes it (a same-size change in the middle of a
    chapter over 2 MiB does not: reading whole 4 GB chapters would cost too much).
    A zero-length file hashes as size 0 and no bytes. A file that cannot be read
    hashes its absolute path instead, so each unreadable file stays distinct and
    the orchestrator can give it its own error row.
    """
    h = hashlib.sha256(ID_VERSION)
    for path in paths:
        h.update(_chapter_digest(Path(path)))
    return h.hexdigest()[:16]


def _chapter_digest(path: Path) -> bytes:
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            size = f.seek(0, os.SEEK_END)
            h.update(b"size\0" + size.to_bytes(8, "little"))
            f.seek(0)
            h.update(f.read(ID_CHUNK))
            if size > ID_CHUNK:  # the tail, never re-reading bytes of the head
                f.seek(max(ID_CHUNK, size - ID_CHUNK))
                h.update(f.read())
    except OSError as err:
        log.warning("%s: cannot read for its id (%s); id derived from its path", path,
                    err.strerror or err)
        h = hashlib.sha256(b"unreadable\0" + str(path.absolute()).encode("utf-8", "surrogateescape"))
    return h.digest()
