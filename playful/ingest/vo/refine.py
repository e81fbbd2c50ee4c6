"""Offline refinement of a VO track without IMU: bundle adjustment of every segment, in overlapping windows.

At ``VisualOdometry.finish`` the whole recording is known, so every segment's poses
and landmarks are refined together (``bundle``), and rotations and depths share
the evidence of all frames that see a point instead of one frame's PnP.

Landmarks are keyed by map: a track triangulated again by a later map of the
segment is another point (the maps' coordinates agree only as well as the
replacement's scale guess). Each frame observes its own map's landmarks, a map's
first view also those of the map before, which links them. Only landmarks seen
``BA_MIN_VIEWS`` times and poses that see ``min_points`` of them take part; the
others keep their poses. Each window is adjusted twice: the second time without
the observations the first left more than ``BA_GATE_PX`` off.
"""

from __future__ import annotations

import logging

import numpy as np

from playful.ingest.vo.bundle import bundle_adjust

log = logging.getLogger("playful.ingest.vo")

__all__ = ["refine_segments"]

BA_MIN_VIEWS = 3       # observations of a landmark that enter the bundle adjustment
BA_WINDOW = 60         # poses per bundle adjustment (a segment is refined in overlapping windows)
BA_OVERLAP = 15        # ... of which the first are held from the window before
BA_HUBER_PX = 0.5      # px where the bundle adjustment's loss turns linear: about twice the KLT noise
BA_GATE_PX = 1.5       # px: observations further than this from the adjusted poses leave for a second pass


def refine_segments(frames: list, points: dict, map_first: dict, focal: float, min_points: int) -> None:
    """Refine in place the poses (``R``, ``C``) of the valid ``frames`` and the landmarks ``points``
    (``(map, track id) -> (3,)``); ``map_first`` gives each map's first view."""
    from threadpoolctl import threadpool_limits

    # one BLAS thread: the products are small, and more threads spin between them (replaying the
    # benchmark's 18 recordings: the same wall time, 20 % less CPU for the whole VO)
    with threadpool_limits(1, user_api="blas"):
        _refine_segments(frames, points, map_first, focal, min_points)


def _refine_segments(frames: list, points: dict, map_first: dict, focal: float, min_points: int) -> None:
    first = {id(k): m for m, k in map_first.items()}
    current = -1
    frame_maps: list[tuple[int, ...]] = []
    for f in frames:
        if id(f) in first:
            new = first[id(f)]
            frame_maps.append((current, new) if current >= 0 else (new,))
            current = new
        else:
            frame_maps.append((current,))
    for seg in sorted({f.segment for f in frames if f.valid}):
        sel = [i for i, f in enumerate(frames) if f.valid and f.segment == seg and f.R is not None]
        # windows of BA_WINDOW poses, each holding the last BA_OVERLAP of the one before (their
        # pose and scale carry on): the cost stays linear in the recording's length
        start = 0
        while len(sel) - start >= 3:
            win = sel[start:start + BA_WINDOW]
            _adjust(frames, points, win, frame_maps, focal, min_points, held=0 if start == 0 else BA_OVERLAP)
            if start + BA_WINDOW >= len(sel):
                break
            start += BA_WINDOW - BA_OVERLAP


def _adjust(frames: list, points: dict, sel: list[int], frame_maps: list[tuple[int, ...]], focal: float,
            min_points: int, held: int) -> None:
    """Bundle adjustment of the frames ``sel`` (indices), the first ``held`` of them fixed (at
    least the first that sees enough landmarks), and the landmarks they see."""
    cam, pt, obs, pid = [], [], [], {}
    for c, i in enumerate(sel):
        f = frames[i]
        for m in frame_maps[i]:
            for j, t in enumerate(f.ids):
                key = (m, int(t))
                if key in points:
                    cam.append(c)
                    pt.append(pid.setdefault(key, len(pid)))
                    obs.append(f.xn[j])
    if len(obs) < 3 * min_points:
        return
    cam, pt, obs = np.array(cam), np.array(pt), np.array(obs)
    # points seen once or twice constrain little; poses seeing few points stay as they are
    keep = np.bincount(pt, minlength=len(pid))[pt] >= BA_MIN_VIEWS
    cam, pt, obs = cam[keep], pt[keep], obs[keep]
    if len(obs) < 3 * min_points:
        return
    keys = list(pid)
    used, pt = np.unique(pt, return_inverse=True)
    X = np.array([points[keys[u]] for u in used])
    sees = np.bincount(cam, minlength=len(sel)) >= min_points
    free = sees.copy()
    free[:held] = False
    if free.sum() < 2:
        return
    if not sees[:held].any():
        free[np.argmax(free)] = False  # the gauge: the first pose the points hold stays
    frs = [frames[i] for i in sel]
    R = np.array([f.R for f in frs])
    C = np.array([f.C for f in frs])
    try:
        R, C, X, err = bundle_adjust(R, C, X, cam, pt, obs, free, focal, huber_px=BA_HUBER_PX)
        # Huber's linear tails still let a track that slides along an edge or switches to another
        # corner pull every pose that sees it; a second pass without the observations that
        # disagree with the adjusted poses (ORB-SLAM's local BA does the same) takes its pull away
        keep = err < BA_GATE_PX
        keep &= np.bincount(pt[keep], minlength=len(X))[pt] >= BA_MIN_VIEWS
        free2 = free & (np.bincount(cam[keep], minlength=len(sel)) >= min_points)
        if not keep.all() and free2.sum() >= 2:
            R, C, X, _ = bundle_adjust(R, C, X, cam[keep], pt[keep], obs[keep], free2, focal,
                                       huber_px=BA_HUBER_PX)
    except (ValueError, np.linalg.LinAlgError) as e:  # a degenerate problem: keep the poses
        log.debug("VO bundle adjustment at %.2f s failed: %s", frs[0].time, e)
        return
    if not (np.isfinite(R).all() and np.isfinite(C).all() and np.isfinite(X).all()):
        return
    for i, f in enumerate(frs):
        f.R, f.C = R[i], C[i]
    for u, x in zip(used, X):
        points[keys[u]] = x
