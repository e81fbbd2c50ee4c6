"""Whether the VO's compiled kernels (``kernels``, numba) can be used here, loaded once per process.

Without IMU the VO's inner loops (the bundle adjustment's per-observation work, the
known-rotation centre's RANSAC) run in numba's kernels; where numba cannot be imported (not
installed, or a release that refuses this numpy) or cannot compile or cache them (a read-only
install and home), they run in numpy instead, with a warning, once: the same method, to
rounding, and a slower vision-only ingest. With IMU the VO needs neither, and numba is never
imported.
"""

from __future__ import annotations

import importlib
import logging
import threading

log = logging.getLogger("playful.ingest.vo")

__all__ = ["kernels"]

_UNSET = object()
_MODULE = _UNSET
_LOCK = threading.Lock()


def kernels(required: bool = False):
    """The compiled kernels (``playful.ingest.vo.kernels``), or None where they cannot be used;
    ``required``: raise instead. The first call imports numba and loads them (about 0.6 s; the
    first run after an install also compiles them, seconds, then cached)."""
    global _MODULE
    if _MODULE is not _UNSET and not (required and _MODULE is None):
        return _MODULE
    with _LOCK:  # tracking and the refinement's thread may be first at once: one import, one warning
        if _MODULE is not _UNSET and not (required and _MODULE is None):
            return _MODULE
        try:
            module = importlib.import_module("playful.ingest.vo.kernels")
            module.check()  # compiles them or loads them from the cache, so that failing shows here
        except Exception as err:  # noqa: BLE001 - no numba, one that refuses this numpy, a read-only cache
            if required:
                raise
            log.warning("numba's kernels cannot be used (%s: %s): the VO's bundle adjustment and solvers run in "
                        "numpy, which makes a vision-only ingest about 1.3x as long", type(err).__name__, err)
            module = None
        _MODULE = module
    return _MODULE
