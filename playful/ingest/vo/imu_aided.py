"""VO with rotations from the IMU (CORI, CORI x IORI or integrated GYRO): vision solves for positions only.

Each frame's camera-to-world rotation comes from the gpmd track (``playful.ingest.imu_rotation``),
relative to the first tracked frame's. It also predicts where each feature moves (KLT's
initial flow), which keeps tracks through fast turns, so the tracker needs less (``Tracker.for_vo``).
A map starts from a known-rotation two-view problem: each correspondence gives
``t . (R x1 x x2) = 0``, a 2-point RANSAC and least squares (sign by cheirality); frames are
posed by a linear 2-point centre solve on the landmarks. Where the IMU has a gap (no rotation
at a frame), that frame falls back on the images alone (``vision``).

A map that runs out of landmarks (a fast turn) is replaced within the segment: the new map's
first view is the last posed frame (the frame that lost the map waits like any other, so the
step into it is not forced to zero), and its scale comes from the old map (``scale``). The
per-frame solution meets the accuracy targets, so there is no bundle adjustment, and numba is
never imported.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np

from playful.ingest.vo.frames import Frame, Parallax, State
from playful.ingest.vo.lifecycle import Odometry
from playful.ingest.vo.options import Thresholds, VOOptions
from playful.ingest.vo.solvers import centre_known_rotation, translation_known_rotation
from playful.ingest.vo.tracker import Tracker
from playful.ingest.vo.vision import TwoView, Verdict, parallax_px, vision_pose, vision_two_view

log = logging.getLogger("playful.ingest.vo")

__all__ = ["ImuAidedOdometry"]

Rotation = Callable[[float], "np.ndarray | None"]  # time s -> (3, 3) camera-to-world, None in a gap


class ImuAidedOdometry(Odometry):
    """Rotations from ``rotation`` (see the module docstring), translations from the images."""

    imu = True
    compiled_solvers = False  # the numpy solvers: numba's import would cost more than they save here

    def __init__(self, camera, options: VOOptions, rotation: Rotation):
        t = options.tuning
        super().__init__(camera, options, Tracker.for_vo(camera, options.mask, True, options.max_features, t),
                         Thresholds.for_camera(camera, t, t.init_px, t.min_inliers))
        self.rotation = rotation
        self._origin: np.ndarray | None = None  # the first rotation's inverse
        self._last: np.ndarray | None = None    # the latest observed frame's rotation

    def rotation_at(self, time: float) -> tuple[np.ndarray | None, np.ndarray | None]:
        R = self.rotation(time)
        R_imu = None
        if R is not None:
            if self._origin is None:
                self._origin = R.T
            R_imu = self._origin @ R
        last, self._last = self._last, R_imu
        return R_imu, None if R_imu is None or last is None else R_imu.T @ last

    def two_view(self, first: Frame, fr: Frame, x1: np.ndarray, x2: np.ndarray, need: float) -> TwoView:
        if first.R_imu is None or fr.R_imu is None:  # a gap in the IMU's rotations
            return vision_two_view(fr, x1, x2, need, self.th, self.tuning, self.opt.seed)
        R21 = fr.R_imu.T @ first.R_imu  # X2 = R21 X1 + t21
        fr.par = Parallax(first, parallax_px(x1, x2, R21, self.th.f))
        if fr.par.px < self.th.init_px:
            return TwoView(Verdict.TURNED, R21)
        t21, inl = translation_known_rotation(x1, x2, R21, self.th.ransac, self.opt.seed,
                                              self.tuning.ransac_iterations)
        return TwoView(Verdict.WAIT) if t21 is None else TwoView(Verdict.BASELINE, R21, t21, inl)

    def start_rotation(self, fr: Frame, last: Frame | None) -> np.ndarray:
        if fr.R_imu is not None:
            return fr.R_imu
        return last.R.copy() if last is not None else np.eye(3)

    def go_on_from(self, fr: Frame, shares: list[Frame], waiting: list[Frame]) -> tuple[Frame | None, list[Frame]]:
        if fr.R_imu is None:  # a gap: as without IMU, the latest (see VisualOnlyOdometry.go_on_from)
            return (shares[-1] if shares else None), []
        if not shares:
            return None, []
        # the earliest: the longest baseline, and the frames after it, which a rotation gave zero steps
        # while the first view's tracks died out (the camera may have started to move), get poses on
        # the new map instead
        roll = shares[0]
        return roll, waiting[next(i for i, p in enumerate(waiting) if p is roll) + 1:]

    def pose(self, fr: Frame, X: np.ndarray, x: np.ndarray, prev: Frame | None):
        kf = self.map.keyframe
        if fr.R_imu is not None and kf is not None and kf.R_imu is not None:
            C, inl = centre_known_rotation(fr.R_imu, X, x, self.th.ransac, self.opt.seed, False,
                                           self.tuning.ransac_iterations)
            return fr.R_imu, C, inl
        return vision_pose(fr, kf, X, x, prev, self.th, self.tuning, self.opt.seed, False)

    def lose_map(self, fr: Frame, prev: Frame | None, reason: str) -> None:
        """A new map from the last posed frame, in the same segment (the centre carries over), where
        the IMU gives this frame's rotation and the previous frame is posed; otherwise a failure."""
        if fr.R_imu is None or prev is None or not prev.valid or prev is not self.frames[-2]:
            self._fail(fr, reason)
            return
        log.debug("VO frame at %.3f s: new map (%s); speed guess %.3g", fr.time, reason, self.scale.speed_guess())
        self.scale.map_lost(self.map.landmarks)
        self.map.reset()
        # the new map's first view is the last posed frame, not this one: a first view here would keep
        # the previous centre, a zero step while the camera moves; this frame waits (a rotation-only
        # step, or a pose on the new map once it starts)
        self.initialisation.begin(prev)
        self.state = State.RELOCALISING
        self.initialisation.step(fr)
