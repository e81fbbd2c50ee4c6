"""Starting a map from two views, for both strategies: a first view, the frames that wait with it, the map.

The first view is a posed frame: a fresh one at the last known centre (:meth:`Initialisation.start`),
the last posed frame of a lost map, or a waiting frame an initialisation goes on from. Each
later frame is compared with it (the strategy's ``two_view``):

- a rotation explains its motion: it keeps the first view's centre (a zero step: a camera that
  only turns makes zero steps, not noise) and waits, posed;
- too little parallax, or no solution: it waits, unposed;
- a baseline: the map starts (:meth:`Initialisation._build`). Inliers are triangulated into
  landmarks, the waiting frames get poses on the new map (those PnP cannot place keep the pose
  a rotation gave them, moved along the baseline as far as their parallax says where it is
  known), and so do the frames just before the first view that kept its centre, after which
  the map is shifted so that the earliest of them keeps its centre.

An initialisation whose first view's tracks are gone goes on from a waiting frame a rotation
placed that still shares tracks with the current one (the strategy's ``go_on_from``), else
starts again at the current frame. One that has not succeeded for ``init_timeout_s`` goes on
from its latest placed waiting frame (a fresh first view at the next frame would be a zero step
into it); its other waiting frames stay invalid unless a rotation explained their motion, and
so do those of an initialisation a failure ends.
"""

from __future__ import annotations

import logging
from typing import Protocol

import cv2
import numpy as np

from playful.ingest.vo.frames import Frame, State, common
from playful.ingest.vo.map import LocalMap
from playful.ingest.vo.options import Thresholds, VOTuning
from playful.ingest.vo.scale import ScalePrior
from playful.ingest.vo.solvers import bearing, triangulate
from playful.ingest.vo.vision import TwoView, Verdict

log = logging.getLogger("playful.ingest.vo")

__all__ = ["Initialisation"]


class Owner(Protocol):
    """What an initialisation reads and changes of the odometry it belongs to."""

    frames: list[Frame]
    segment: int
    maps: int                    # maps started so far; the latest's id
    map_first: dict[int, Frame]  # map id -> its first view
    map: LocalMap
    scale: ScalePrior
    th: Thresholds
    tuning: VOTuning
    state: State

    def two_view(self, first: Frame, fr: Frame, x1: np.ndarray, x2: np.ndarray, need: float) -> TwoView: ...

    def start_rotation(self, fr: Frame, last: Frame | None) -> np.ndarray: ...

    def go_on_from(self, fr: Frame, shares: list[Frame], waiting: list[Frame]) -> tuple[Frame | None, list[Frame]]:
        ...

    def pose_on_map(self, fr: Frame, prev: Frame) -> None: ...


class Initialisation:
    """The first view and waiting frames of the map being started (see the module docstring)."""

    def __init__(self, vo: Owner):
        self.vo = vo
        self.first: Frame | None = None
        self.waiting: list[Frame] = []

    def begin(self, first: Frame, waiting: list[Frame] | None = None) -> None:
        assert first.valid, "a first view is a posed frame"
        self.first, self.waiting = first, [] if waiting is None else waiting

    def clear(self) -> None:
        self.first, self.waiting = None, []

    def step(self, fr: Frame) -> None:
        """Take the next frame (it has enough tracks) while no map poses frames."""
        if self.vo.state is State.LOST:
            self.start(fr)
            return
        ia, ib = common(self.first, fr)
        if len(ia) < self.vo.tuning.min_tracks:  # the first view's tracks are gone
            if not self._go_on(fr):
                self.start(fr)
                return
            ia, ib = common(self.first, fr)
        self._second_view(fr, ia, ib)

    def start(self, fr: Frame) -> None:
        """``fr`` becomes the first view of a new map, at the last known centre (or the origin): within
        a segment this continues the trajectory; after a failure it starts a new segment's coordinates."""
        vo = self.vo
        last = next((f for f in reversed(vo.frames) if f.valid and f is not fr), None)
        fr.C = last.C.copy() if last is not None else np.zeros(3)
        fr.R = vo.start_rotation(fr, last)
        fr.valid, fr.quality = True, 0.0
        self.begin(fr)
        if vo.state is State.LOST:
            vo.state = State.INITIALISING

    def expire(self, force: bool = False) -> None:
        """End the initialisation where it timed out (``force``: in any case, as a failure or the end of
        the recording does): waiting frames a rotation explained become zero steps, and on a timeout the
        latest placed one becomes the first view."""
        vo = self.vo
        if vo.state not in (State.INITIALISING, State.RELOCALISING):
            return
        if not (force or vo.frames[-1].time - self.first.time > vo.tuning.init_timeout_s):
            return
        self._place_explained()
        roll = None if force else next((p for p in reversed(self.waiting) if p.valid and p.segment == vo.segment),
                                       None)
        if roll is None:
            self.clear()
            vo.state = State.LOST
        else:
            self.begin(roll)

    # ---- a frame against the first view ---------------------------------------------------

    def _second_view(self, fr: Frame, ia: np.ndarray, ib: np.ndarray) -> None:
        k, vo = self.first, self.vo
        view = vo.two_view(k, fr, k.xn[ia], fr.xn[ib], self._parallax_needed(fr.time - k.time))
        if view.verdict is Verdict.TURNED:
            fr.R, fr.C, fr.valid, fr.quality = k.R @ view.R21.T, k.C.copy(), True, len(ia) / max(len(fr.ids), 1)
            self.waiting.append(fr)
        elif view.verdict is Verdict.BASELINE and view.inliers.sum() >= vo.tuning.min_inliers:
            self._build(fr, ia, ib, view)
        else:
            self._wait(fr)

    def _wait(self, fr: Frame) -> None:
        self.waiting.append(fr)
        self.expire()

    def _parallax_needed(self, waited: float) -> float:
        """Compensated parallax (px) a map starts on after ``waited`` s: ``init_px``, easing after
        ``init_ease_s`` to ``init_ease_to`` of it at the timeout. A camera drifting slowly over a far
        scene may never reach the full parallax before the timeout, and each restart throws the
        baseline away."""
        t, need = self.vo.tuning, self.vo.th.init_px
        if waited <= t.init_ease_s:
            return need
        eased = (waited - t.init_ease_s) / (t.init_timeout_s - t.init_ease_s)
        return need * max(t.init_ease_to, 1.0 - (1.0 - t.init_ease_to) * eased)

    def _place_explained(self) -> None:
        """Waiting frames whose motion a rotation explained to within the parallax a map needs (no
        map was possible: too little translation) become zero steps."""
        k = self.first
        for p in self.waiting:
            if not p.valid and p.R_rel is not None:
                p.R, p.C, p.valid, p.quality = k.R @ p.R_rel.T, k.C.copy(), True, 0.0

    def _go_on(self, fr: Frame) -> bool:
        """The first view's tracks are gone: go on from a waiting frame a rotation placed that shares
        tracks with ``fr`` (which one, the strategy says); False where there is none."""
        waiting, t = self.waiting, self.vo.tuning
        self._place_explained()
        shares = [q for q in waiting if q.valid and q.segment == fr.segment
                  and len(common(q, fr)[0]) >= t.min_tracks]
        roll, after = self.vo.go_on_from(fr, shares, waiting)
        if roll is None:
            self.clear()
            return False
        self.begin(roll, after)
        return True

    # ---- the map ----------------------------------------------------------------------------

    def _build(self, fr: Frame, ia: np.ndarray, ib: np.ndarray, view: TwoView) -> None:
        """Start the map on the first view and ``fr``, or let ``fr`` wait where too few points triangulate."""
        vo, t, k, inl = self.vo, self.vo.tuning, self.first, view.inliers
        first_map = vo.maps == 0 and vo.segment == 0  # the recording's first, before any failure: the unit
        baseline = 1.0 if first_map else max(vo.scale.speed_guess() * self._moving_time(k, fr), 1e-9)
        vo.maps += 1
        R1, C1 = k.R, k.C
        fr.R = R1 @ view.R21.T
        fr.C = C1 - baseline * (fr.R @ view.t21)
        X, s, u, ang = triangulate(C1, bearing(k.xn[ia][inl]) @ R1.T, fr.C, bearing(fr.xn[ib][inl]) @ fr.R.T)
        good = (s > 0) & (u > 0) & (ang > t.min_angle_deg * 0.5)
        if good.sum() < t.min_inliers:
            self._wait(fr)
            return
        ids = fr.ids[ib][inl]
        f = None if first_map else vo.scale.factor(ids[good], X[good], C1, t.min_shared)
        if f is not None:  # the scale of the map that was lost
            X = C1 + (X - C1) * f
            fr.C = C1 + (fr.C - C1) * f
        vo.map.begin(k, fr, ids, X, ang, good, ia)
        k.valid, k.quality = True, float(inl.mean())
        fr.valid, fr.quality = True, float(inl.mean())
        vo.map_first[vo.maps] = k
        waiting = self.waiting
        self.clear()
        vo.state = State.TRACKING
        prev = self._place_waiting(fr, k, waiting)
        self._relocalise_before(k, waiting)
        vo.scale.record(prev, fr)

    def _moving_time(self, k: Frame, fr: Frame) -> float:
        """How long the camera moved between the first view ``k`` and ``fr``, for the speed prior of
        the baseline: the whole interval, unless the waiting frames' parallax to ``k`` says that the
        camera stood still for part of it (parallax grows with the distance from ``k``: from the
        latest frame at no more than half of ``fr``'s, extrapolated back to zero)."""
        dt = fr.time - k.time
        if fr.par is None or fr.par.first is not k or fr.par.px <= 0:
            return dt
        P = fr.par.px
        a = next((p for p in reversed(self.waiting) if p.par is not None and p.par.first is k
                  and p.par.px <= 0.5 * P), None)
        if a is None:
            return dt
        return float(np.clip((fr.time - a.time) * P / max(P - a.par.px, 1e-9), 0.0, dt))

    def _place_waiting(self, fr: Frame, k: Frame, waiting: list[Frame]) -> Frame:
        """The frames between the two views: PnP on the new map, else the pose a rotation gave them,
        moved along the baseline as far as their parallax says (where it is known). The last posed."""
        prev = k
        for p in waiting:
            before = (p.R, p.C, p.valid, p.quality)
            self.vo.pose_on_map(p, prev)
            if not p.valid and before[2]:
                p.R, p.C, p.valid, p.quality = before
                if (p.par is not None and p.par.first is k and fr.par is not None and fr.par.first is k
                        and p.par.px > self.vo.th.still_px):
                    p.C = k.C + min(p.par.px / fr.par.px, 1.0) * (fr.C - k.C)
            if p.valid:
                prev = p
        return prev

    def _relocalise_before(self, k: Frame, waiting: list[Frame]) -> None:
        """Frames just before the new map's first view ``k`` that keep its centre (zero steps a rotation
        gave them: the camera may have started to move while an earlier first view's tracks died out,
        or before a timeout) and see the new map: their poses by PnP on it, the map shifted so that the
        earliest of them keeps its centre (a zero step into it, none after)."""
        vo = self.vo
        run = self._posed_before(k)
        if not run:
            return
        first, C0 = run[-1][0], run[-1][1][1]
        o = C0 - first.C
        for f in [r for r, _ in run] + [k, vo.map.keyframe] + [p for p in waiting if p.valid]:
            f.C = f.C + o
        vo.map.shift(o)
        vo.map_first[vo.maps] = first  # the bundle adjustment links the maps there

    def _posed_before(self, k: Frame) -> list[tuple[Frame, tuple]]:
        """The frames before ``k`` (latest first) that kept its centre and PnP places on the new map,
        each with the pose it had; none where OpenCV fails on one (all keep their poses then)."""
        vo = self.vo
        i = next((j for j in range(len(vo.frames) - 1, -1, -1) if vo.frames[j] is k), None)
        if i is None or k.C is None:
            return []
        run, nxt = [], k
        try:
            for f in reversed(vo.frames[max(0, i - vo.tuning.relocalise_frames):i]):
                if not (f.valid and f.segment == k.segment and f.C is not None and np.array_equal(f.C, k.C)):
                    break
                saved = (f.R, f.C, f.valid, f.quality)
                vo.pose_on_map(f, nxt)
                if not f.valid:
                    f.R, f.C, f.valid, f.quality = saved
                    break
                run.append((f, saved))
                nxt = f
        except cv2.error as err:  # a degenerate configuration: these frames keep their rotation poses
            log.debug("VO frame at %.3f s: %s", f.time, err)
            f.R, f.C, f.valid, f.quality = saved
            for g, before in run:
                g.R, g.C, g.valid, g.quality = before
            return []
        return run
