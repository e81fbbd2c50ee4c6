"""VO from the images alone: rotations from two-view geometry and PnP, refined by bundle adjustment.

Rotation comes from the essential matrix at initialisation and from PnP afterwards, replaced
by the rotation of an essential matrix to the last keyframe where the two agree (``vision``).
Vision-only rotations are the weak part of the per-frame solvers (a 0.1 deg error turns a
2 cm step at 1 m into a 5 deg direction error), so two bundle adjustments share every
frame's evidence (``refine``):

- tracking's own: every ``local_ba_every`` localised frames, the map's latest
  ``local_ba_frames`` valid frames and their landmarks, tracking going on from the result. In
  a blank room the per-frame solvers drift into turning while the camera walks sideways, PnP
  on landmarks triangulated from those poses drifts on, and a window adjusted over seconds of
  that stays in the wrong minimum; adjusted from half a second of drift, the poses come back;
- the refinement: every segment in overlapping windows, each taken as soon as its frames are
  frozen and adjusted on a worker thread while tracking goes on.

Both run with numpy's BLAS at one thread, from construction to :meth:`close`: the adjustments'
products are small and more threads spin between them, and the count must not change while
two threads adjust (``refine.adjust_window``). A lost map is a failure here (PnP keeps the map
down to ``min_landmarks_no_imu`` inliers, and the adjustments repair the weaker poses), but the
next segment's map still takes its scale from the last one, as a replaced map does.
"""

from __future__ import annotations

from contextlib import ExitStack

import numpy as np
from threadpoolctl import threadpool_limits

from playful.ingest.vo import compiled
from playful.ingest.vo.frames import Frame
from playful.ingest.vo.lifecycle import Odometry
from playful.ingest.vo.options import Thresholds, VOOptions
from playful.ingest.vo.refine import Refinement, adjust_latest
from playful.ingest.vo.tracker import Tracker
from playful.ingest.vo.vision import TwoView, normalised_normals, vision_pose, vision_two_view

__all__ = ["VisualOnlyOdometry"]


class VisualOnlyOdometry(Odometry):
    """Everything from the images (see the module docstring). ``threaded``: the refinement's windows
    are adjusted on a worker thread (the same poses, to the bit, as adjusting each as it is taken).

    Holds numpy's BLAS at one thread until :meth:`finish` or :meth:`close`, which must run in the
    thread that made it: threadpoolctl lets only one thread set OpenBLAS's limit."""

    imu = False

    def __init__(self, camera, options: VOOptions = VOOptions(), *, threaded: bool = True):
        t = options.tuning
        super().__init__(camera, options, Tracker.for_vo(camera, options.mask, False, options.max_features, t),
                         Thresholds.for_camera(camera, t, t.init_px_no_imu, t.min_landmarks_no_imu))
        # (map, track id) -> latest landmark, for the refinement (which prunes it)
        self.points: dict[tuple[int, int], np.ndarray] = {}
        self.refinement = Refinement(self.frames, self.points, self.map_first, self.th.f, t.min_inliers,
                                     threaded=threaded, tuning=t)
        self.local_adjustments = 0  # tracking's local bundle adjustments done
        self._compiled: bool | None = None  # see compiled_solvers
        self._since_local = 0  # frames localised since the last local bundle adjustment
        self._blas = ExitStack()
        self._blas.enter_context(threadpool_limits(1, user_api="blas"))

    @property
    def compiled_solvers(self) -> bool:
        """Whether the solvers' inner loops run in numba's kernels (where they can be used): decided
        once for the whole recording, at the first frame that needs them, in the thread that poses
        frames (numba's import then overlaps decoding instead of holding up its start)."""
        if self._compiled is None:
            self._compiled = compiled.kernels() is not None
        return self._compiled

    def close(self) -> None:
        """End the refinement's thread and give BLAS its threads back (idempotent)."""
        self.refinement.close()
        self._blas.close()

    # ---- the strategy -------------------------------------------------------------------------

    def rotation_at(self, time: float) -> tuple[None, None]:
        return None, None

    def edge_normals(self, pts: np.ndarray, xn: np.ndarray) -> np.ndarray:
        return normalised_normals(self.cam, pts, xn, self.tracker.normals)

    def two_view(self, first: Frame, fr: Frame, x1: np.ndarray, x2: np.ndarray, need: float) -> TwoView:
        return vision_two_view(fr, x1, x2, need, self.th, self.tuning, self.opt.seed)

    def start_rotation(self, fr: Frame, last: Frame | None) -> np.ndarray:
        return last.R.copy() if last is not None else np.eye(3)

    def go_on_from(self, fr: Frame, shares: list[Frame], waiting: list[Frame]) -> tuple[Frame | None, list[Frame]]:
        # the latest: a fresh first view here would keep the last rotation, not this frame's
        return (shares[-1] if shares else None), []

    def pose(self, fr: Frame, X: np.ndarray, x: np.ndarray, prev: Frame | None):
        return vision_pose(fr, self.map.keyframe, X, x, prev, self.th, self.tuning, self.opt.seed,
                           self.compiled_solvers)

    def lose_map(self, fr: Frame, prev: Frame | None, reason: str) -> None:
        self._fail(fr, reason)

    def segment_failed(self) -> None:
        # actions are normalised per recording, so the next segment's map takes its scale from
        # landmarks seen again or the scene's distance, as a replaced map does
        if self.map.landmarks:
            self.scale.remember(self.map.landmarks)

    # ---- the bundle adjustments ---------------------------------------------------------------

    def landmark_added(self, track: int, X: np.ndarray) -> None:
        self.points[(self.maps, track)] = X.copy()  # not a view: it would hold the whole triangulation

    def after_pose(self, fr: Frame) -> None:
        self._since_local += 1
        if self._since_local >= self.tuning.local_ba_every:
            self._since_local = 0
            self._local_adjust(fr)

    def _local_adjust(self, fr: Frame) -> None:
        """Bundle-adjust the map's latest valid frames up to ``fr`` that are not frozen, with its
        landmarks, and track on from the adjusted poses and points."""
        lo = max(self._frozen_to, self.map_first[self.maps].index)
        frames = [f for f in self.frames[lo:fr.index + 1] if f.valid and f.segment == fr.segment]
        adjusted = adjust_latest(frames, self.map.landmarks, self.maps, self.th.f, self.tuning.min_inliers,
                                 self.tuning)
        if adjusted is not None:
            self.local_adjustments += 1
            for track, X in adjusted:
                self.map.landmark(track, X)

    def released_before(self, frozen: int) -> int:
        self.refinement.advance(frozen)
        return self.refinement.released

    def finish_adjustments(self) -> list[tuple[float, int]]:
        self.refinement.finish()
        return self.refinement.residuals
