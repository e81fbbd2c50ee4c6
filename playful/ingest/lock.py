"""The catalog lock: one writer at a time, readers never see a half-written recording.

``catalog/catalog.lock`` carries an OS file lock (``flock``): ``play ingest`` holds it
exclusively for its whole run, ``play shard`` holds it shared while it reads. The OS
releases the lock when its holder exits by any means, kill -9 included, so a lock
never needs removing by hand; the file itself is kept. While a writer holds it, the
file holds the writer's pid, for the message of whoever waits.

    with catalog_lock(catalog, wait=False):   # CatalogBusy (a ValueError) if held
        ...
"""

from __future__ import annotations

import errno
import fcntl
import logging
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

log = logging.getLogger(__name__)

LOCK_FILE = "catalog.lock"


class CatalogBusy(ValueError):
    """Another process holds the catalog's lock and the caller would not wait."""

    def __init__(self, catalog: Path, holder: int | None):
        self.catalog, self.holder = Path(catalog), holder
        super().__init__(f"catalog {catalog} is being written by {describe_holder(holder)}; "
                         "try again when it is done, or leave out --no-wait to queue behind it")


def describe_holder(holder: int | None) -> str:
    return f"another play ingest (pid {holder})" if holder is not None else "another process (a reader or an ingest)"


def read_holder(path: Path) -> int | None:
    """The writer's pid recorded in the lock file, if that process still runs."""
    try:
        text = Path(path).read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() and process_alive(int(text)) else None


def process_alive(pid: int) -> bool:
    """True while ``pid`` runs; a zombie (dead, not yet reaped) counts as gone."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # Linux: a zombie still answers kill(0); its state letter says Z
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rpartition(")")[2].split()[0] not in ("Z", "X")
    except (OSError, IndexError):
        return True


@contextmanager
def catalog_lock(catalog: Path, *, shared: bool = False, wait: bool = True,
                 on_wait: Callable[[int | None], None] | None = None) -> Iterator[None]:
    """Hold the catalog's lock (exclusive, or ``shared`` for readers) for the ``with`` block.

    The folder must exist. When the lock is held elsewhere: ``wait=False`` raises
    CatalogBusy naming the writer's pid; otherwise ``on_wait(pid)`` is told (a log
    warning by default) and the call blocks until the holder is done. A reader on a
    folder it cannot write without an existing lock file reads unlocked.
    """
    path = Path(catalog) / LOCK_FILE
    fd = _open(path, shared)
    if fd is None:
        yield
        return
    try:
        _acquire(fd, path, shared, wait, on_wait)
    except BaseException:
        os.close(fd)
        raise
    try:
        if not shared:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        if not shared:
            os.ftruncate(fd, 0)  # an unlocked file names nobody
        os.close(fd)  # releases the lock


def _open(path: Path, shared: bool) -> int | None:
    try:
        return os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
    except OSError as err:
        if not shared or err.errno not in (errno.EACCES, errno.EROFS, errno.EPERM):
            raise
    try:
        return os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    except FileNotFoundError:
        log.debug("%s: no lock file and the folder is read-only; reading unlocked", path.parent)
        return None


def _acquire(fd: int, path: Path, shared: bool, wait: bool, on_wait) -> None:
    mode = fcntl.LOCK_SH if shared else fcntl.LOCK_EX
    try:
        fcntl.flock(fd, mode | fcntl.LOCK_NB)
        return
    except BlockingIOError:
        holder = read_holder(path)
    if not wait:
        raise CatalogBusy(path.parent, holder)
    if on_wait is not None:
        on_wait(holder)
    else:
        log.warning("catalog %s is being written by %s; waiting for it to finish", path.parent,
                    describe_holder(holder))
    fcntl.flock(fd, mode)
