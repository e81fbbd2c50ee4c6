"""Refinement of a VO track without IMU: bundle adjustment of every segment, in overlapping windows.

Every segment's poses and landmarks are refined together (``bundle``), so that
rotations and depths share the evidence of all frames that see a point instead
of one frame's PnP. :class:`Refinement` takes each window of ``ba_window`` poses
as soon as its frames are frozen (nothing the state machine does can change them
any more: ``frames.frozen_before``), while the recording is still being tracked,
and adjusts it on a thread of its own; the last window of a segment waits for the
segment's end. So the adjustment overlaps decoding, and frames let their tracks go
once their window has taken its observations (memory grows by the poses alone,
whatever the recording's length).

A window starts from the landmarks as tracking had triangulated them when it was
taken, or as the window before left them (the same points seen by the poses both
hold): a landmark tracking triangulates again afterwards does not change it.
Windows are adjusted one at a time, in order, from what is taken in the state
machine's thread at a fixed point of the recording, so the result does not depend
on the threads' timing.

Landmarks are keyed by map: a track triangulated again by a later map of the
segment is another point (the maps' coordinates agree only as well as the
replacement's scale guess). Each frame observes its own map's landmarks, a map's
first view also those of the map before, which links them. Only landmarks seen
``ba_min_views`` times and poses that see ``min_points`` of them take part; the
others keep their poses. Each window is adjusted twice: the second time without
the observations the first left more than ``ba_gate_px`` off.

Tracking's own local adjustment (:func:`adjust_latest`) builds its windows with
:func:`observed_window` and adjusts them with :func:`adjust_window`, in the thread
that runs the state machine. Figures: ``VOTuning``'s ``ba_*`` and ``local_ba_*``.
"""

from __future__ import annotations

import logging
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from playful.ingest.vo.bundle import bundle_adjust
from playful.ingest.vo.options import VOTuning

log = logging.getLogger("playful.ingest.vo")

__all__ = ["Refinement", "adjust_latest", "adjust_window", "observed_window", "refine_segments"]


def refine_segments(frames: list, points: dict, map_first: dict, focal: float, min_points: int,
                    tuning: VOTuning = VOTuning()) -> None:
    """Refine in place the poses (``R``, ``C``) of the valid ``frames`` of a finished track, starting
    from the landmarks ``points`` (``(map, track id) -> (3,)``, left as they are); ``map_first``
    gives each map's first view."""
    Refinement(frames, dict(points), map_first, focal, min_points, threaded=False, tuning=tuning).finish()


@dataclass
class Window:
    """One bundle adjustment's problem, as taken from the track (plain arrays: the frames may let
    their tracks go once it is taken)."""

    frames: list          # the window's frames (their R, C are read when it is adjusted)
    cam: np.ndarray       # (k,) observing frame (position in ``frames``)
    pt: np.ndarray        # (k,) observed landmark (position in ``keys``)
    obs: np.ndarray       # (k, 2) normalised observations
    normals: np.ndarray | None  # (k, 2) their edge normals (zero off edges), None: not known
    keys: list            # (map, track id) of each landmark
    X: np.ndarray         # (m, 3) the landmarks as tracking had them
    held: int             # the first ``held`` poses stay (the window before adjusted them)


class Refinement:
    """Windowed bundle adjustment of a track that is still growing (see the module docstring).

    The state machine calls :meth:`advance` after each frame with how far its frames are
    frozen, and :meth:`finish` at the end. ``threaded``: windows are adjusted on a worker
    thread, in order; otherwise as soon as they are taken.
    """

    def __init__(self, frames: list, points: dict, map_first: dict, focal: float, min_points: int,
                 threaded: bool = True, tuning: VOTuning = VOTuning()):
        self.frames, self.points, self.map_first = frames, points, map_first
        self.focal, self.min_points, self.tuning = focal, min_points, tuning
        self.taken = 0                # frames before this index are taken (their windows, if any, too)
        self._maps: list[tuple[int, ...]] = []  # the maps each frame of the open segment observes
        self._map = -1                # the map of the latest taken frame
        self._segment: int | None = None
        self._sel: list = []          # valid frames of the open segment
        self._where: list[int] = []   # ... their indices in ``frames``
        self._start = 0               # the next window's first position in _sel
        self._ran_to = 0              # end (in _sel) of the segment's last window
        self._held = 0                # poses the next window holds: none in a segment's first
        self._refined: dict = {}      # landmarks as the last window left them (those its held poses see)
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="playful-ba") if threaded else None
        self.residuals: list[tuple[float, int]] = []  # (p90 px, observations) of each window's first pass
        self._running: list[Future] = []

    def advance(self, frozen: int) -> None:
        """Take the frames before index ``frozen`` (nothing will change them again) and every window
        they complete; frames before :attr:`released` no longer need their tracks."""
        first = {id(k): m for m, k in self.map_first.items()} if frozen > self.taken else {}
        for i in range(self.taken, frozen):
            f = self.frames[i]
            new = first.get(id(f))
            maps = ((self._map, new) if self._map >= 0 else (new,)) if new is not None else (self._map,)
            self._map = maps[-1]
            if f.valid and f.R is not None:
                if f.segment != self._segment:  # a segment's frames come in a row: this one is complete
                    self._close_segment()
                    self._segment, self._start, self._ran_to, self._held = f.segment, 0, 0, 0
                    self._sel, self._where, self._maps = [], [], []
                self._sel.append(f)
                self._where.append(i)
                self._maps.append(maps)
                if len(self._sel) == 1:
                    self._forget()
            if len(self._sel) - self._start >= self.tuning.ba_window:
                self._take()
                self._start += self.tuning.ba_window - self.tuning.ba_overlap
                self._forget()
        self.taken = max(self.taken, frozen)
        done = [fut for fut in self._running if fut.done()]
        self._running = [fut for fut in self._running if fut not in done]
        for fut in done:
            fut.result()  # a window that failed raises here, in the state machine's thread

    @property
    def released(self) -> int:
        """Frames before this index are taken, and no window still to be taken needs their tracks."""
        if self._start < len(self._sel):
            return min(self.taken, self._where[self._start])
        return self.taken

    def finish(self) -> None:
        """Adjust the remaining windows (the track is complete) and wait for every window; a window
        that failed raises here."""
        self.advance(len(self.frames))
        self._close_segment()
        self._segment, self._sel, self._where, self._maps = None, [], [], []
        running, self._running = self._running, []
        try:
            for fut in running:
                fut.result()
        finally:
            self.close()

    def close(self) -> None:
        """End the worker thread once its windows are done (idempotent; never raises: it also runs
        when the recording is given up)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._running = []

    def _forget(self) -> None:
        """Drop what no later window needs: the frames before the next window's first, and the
        landmarks of tracks that ended before it (a track is followed without gaps, and ids grow
        with time, so an id up to that frame's largest that it does not see has ended). Also at a
        segment's first frame: short segments may never fill a window."""
        del self._sel[:self._start], self._where[:self._start], self._maps[:self._start]
        self._ran_to -= self._start
        self._start = 0
        ids = self._sel[0].ids
        if len(ids):
            last, alive = int(ids.max()), set(ids.tolist())
            for k in [k for k in self.points if k[1] <= last and k[1] not in alive]:
                del self.points[k]

    def _close_segment(self) -> None:
        """The open segment's last windows, as the loop over a finished segment runs them."""
        while len(self._sel) - self._start >= 3 and self._ran_to < len(self._sel):
            self._take()
            if self._start + self.tuning.ba_window >= len(self._sel):
                break
            self._start += self.tuning.ba_window - self.tuning.ba_overlap

    def _take(self) -> None:
        # windows of ba_window poses, each holding the last ba_overlap of the one before (their
        # pose and scale carry on): the cost stays linear in the recording's length
        stop = self._start + self.tuning.ba_window
        self._ran_to = stop
        window = self._window(self._sel[self._start:stop], self._maps[self._start:stop], self._held)
        self._held = self.tuning.ba_overlap
        if window is None:
            return
        if self._pool is None:
            self._adjust(window)
        else:
            self._running.append(self._pool.submit(self._adjust, window))

    def _window(self, frames: list, maps: list, held: int) -> Window | None:
        return observed_window(frames, maps, self.points, held, self.min_points, self.tuning.ba_min_views)

    def _adjust(self, w: Window) -> None:
        X = np.array([self._refined.get(k, x) for k, x in zip(w.keys, w.X)])
        out = adjust_window(w, X, self.focal, self.min_points, self.residuals, self.tuning)
        if out is None:  # the landmarks stay as the window before left them
            return
        R, C, X = out
        for f, Ri, Ci in zip(w.frames, R, C):
            f.R, f.C = Ri, Ci
        # the next window holds the last ba_overlap poses: a landmark it shares with this one is
        # seen by them (a track is followed without gaps), so only those are kept
        seen = set(np.unique(w.pt[w.cam >= len(w.frames) - self.tuning.ba_overlap]).tolist())
        self._refined = {w.keys[u]: X[u] for u in seen}


def observed_window(frames: list, maps: list, points: dict, held: int, min_points: int,
                    min_views: int = VOTuning.ba_min_views) -> Window | None:
    """The window of ``frames`` (``maps[i]``: the maps frame i observes) over the landmarks of
    ``points`` (``(map, track id) -> (3,)``) they see ``min_views`` times; None when there are
    too few observations to adjust. Observations in frame order, landmarks in order of first sight."""
    order = list(dict.fromkeys(m for fm in maps for m in fm))  # the maps seen, each a small integer
    slot = {m: i for i, m in enumerate(order)}
    tracks = [[] for _ in order]
    for m, t in points:
        if m in slot:
            tracks[slot[m]].append(t)
    tracks = [np.sort(np.array(ts, np.int64)) for ts in tracks]
    cam, key, rows = [], [], []
    for c, (f, fmaps) in enumerate(zip(frames, maps)):
        for m in fmaps:
            j = np.flatnonzero(_member(f.ids, tracks[slot[m]]))
            cam.append(np.full(len(j), c))
            key.append(f.ids[j] * len(order) + slot[m])  # one integer per (map, track id)
            rows.append((f, j))
    cam, key = np.concatenate(cam), np.concatenate(key)
    if len(key) < 3 * min_points:
        return None
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    rank = np.empty(len(first), np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    pt = rank[inverse]
    # points seen once or twice constrain little; poses seeing few points stay as they are
    keep = np.bincount(pt)[pt] >= min_views
    if keep.sum() < 3 * min_points:
        return None
    obs = np.concatenate([f.xn[j] for f, j in rows])[keep]
    edges = all(f.normals is not None for f in frames)
    normals = np.concatenate([f.normals[j] for f, j in rows])[keep] if edges else None
    cam, pt, key = cam[keep], pt[keep], key[keep]
    _, at, pt = np.unique(pt, return_index=True, return_inverse=True)
    keys = [(order[int(q) % len(order)], int(q) // len(order)) for q in key[at]]
    return Window(list(frames), cam, pt, obs, normals, keys, np.array([points[k] for k in keys]), held)


def _member(ids: np.ndarray, known: np.ndarray) -> np.ndarray:
    """``np.isin(ids, known)`` for a sorted ``known``: a binary search, not the sort ``isin`` does
    at every call (a window makes one call per frame and map)."""
    if not len(known):
        return np.zeros(len(ids), bool)
    return known[np.minimum(np.searchsorted(known, ids), len(known) - 1)] == ids


def adjust_latest(frames: list, landmarks: dict, map_id: int, focal: float, min_points: int,
                  tuning: VOTuning = VOTuning()) -> list[tuple[int, np.ndarray]] | None:
    """Tracking's local adjustment: the latest ``local_ba_frames`` of ``frames`` (a map's valid frames
    in time order; the oldest ``local_ba_held`` of them stay) and the ``landmarks`` (track id ->
    (3,)) of map ``map_id`` they see, adjusted. The poses change in place (the anchors of their
    tracks hold the same arrays); the adjusted landmarks come back as (track id, point), None where
    nothing could be adjusted."""
    frames = frames[-tuning.local_ba_frames:]
    if len(frames) <= tuning.local_ba_held + 2:
        return None
    points = {(map_id, t): x for t, x in landmarks.items()}
    w = observed_window(frames, [(map_id,)] * len(frames), points, tuning.local_ba_held, min_points,
                        tuning.ba_min_views)
    out = None if w is None else adjust_window(w, w.X, focal, min_points, tuning=tuning)
    if out is None:
        return None
    R, C, X = out
    for f, Ri, Ci in zip(frames, R, C):
        f.R[...], f.C[...] = Ri, Ci
    return [(t, x) for (_, t), x in zip(w.keys, X)]


def adjust_window(w: Window, X: np.ndarray, focal: float, min_points: int, residuals: list | None = None,
                  tuning: VOTuning = VOTuning()):
    """(R, C, X) of the window ``w`` adjusted from landmarks ``X``, its first ``w.held`` poses fixed
    (at least the first that sees enough landmarks); None where nothing could be adjusted.

    The refinement's thread and tracking's local adjustment call this at once. The BLAS thread
    count must not change meanwhile: OpenBLAS would then sum otherwise, and the poses would depend
    on the threads' timing. ``VisualOnlyOdometry`` holds one BLAS thread from start to end for that
    (threadpoolctl lets only one thread set OpenBLAS's limit, so a limit around each adjustment
    would not hold in the other). ``residuals``: where given, the first pass's (90th percentile of
    the pixel errors, observations) is appended (the lens check, ``lens``)."""
    cam, pt, obs = w.cam, w.pt, w.obs
    n = len(w.frames)
    sees = np.bincount(cam, minlength=n) >= min_points
    free = sees.copy()
    free[:w.held] = False
    if free.sum() < 2:
        return None
    if not sees[:w.held].any():
        free[np.argmax(free)] = False  # the gauge: the first pose the points hold stays
    R = np.array([f.R for f in w.frames])
    C = np.array([f.C for f in w.frames])
    try:
        R, C, X, err = bundle_adjust(R, C, X, cam, pt, obs, free, focal, huber_px=tuning.ba_huber_px,
                                     normals=w.normals, along=tuning.ba_edge_along)
        if residuals is not None and len(err):
            residuals.append((float(np.percentile(err, 90)), len(err)))
        R, C, X = _second_pass(w, R, C, X, err, free, focal, min_points, tuning)
    except (ValueError, np.linalg.LinAlgError) as e:  # a degenerate problem: keep the poses
        log.debug("VO bundle adjustment at %.2f s failed: %s", w.frames[0].time, e)
        return None
    if not (np.isfinite(R).all() and np.isfinite(C).all() and np.isfinite(X).all()):
        return None
    return R, C, X


def _second_pass(w: Window, R, C, X, err, free, focal: float, min_points: int, tuning: VOTuning):
    """Huber's linear tails still let a track that slides along an edge or switches to another
    corner pull every pose that sees it; a second pass without the observations that disagree with
    the adjusted poses (ORB-SLAM's local BA does the same) takes its pull away."""
    cam, pt, obs = w.cam, w.pt, w.obs
    keep = err < tuning.ba_gate_px
    keep &= np.bincount(pt[keep], minlength=len(X))[pt] >= tuning.ba_min_views
    free2 = free & (np.bincount(cam[keep], minlength=len(w.frames)) >= min_points)
    if keep.all() or free2.sum() < 2:
        return R, C, X
    R, C, X, _ = bundle_adjust(R, C, X, cam[keep], pt[keep], obs[keep], free2, focal, huber_px=tuning.ba_huber_px,
                               along=tuning.ba_edge_along, normals=None if w.normals is None else w.normals[keep])
    return R, C, X
