"""The life cycle both VO strategies share: frames in, the state machine, failures, frozen frames, the track out.

:class:`Odometry` holds the shared parts (the tracker, the map, the scale prior, the
initialisation) and the state (:class:`~playful.ingest.vo.frames.State`); its subclasses say
where rotations come from (``imu_aided``, ``visual_only``). Per tracked frame:

- too few tracks (``min_tracks``): a failure. The frame is invalid, the map is dropped and
  the next frame starts a new segment, whose poses are not comparable with the last's;
- ``TRACKING``: the frame is posed on the map's landmarks (the strategy's ``pose``). A frame
  whose rotation-compensated median flow to the previous one is under ``pause_px`` keeps the
  previous centre (a zero step). Outliers leave the map (a drifting track, a moving object)
  and may come back from a new anchor; a keyframe comes when the compensated parallax to the
  last one exceeds ``keyframe_px`` or too few landmarks remain. Too few landmarks in view or
  too few inliers: the map is lost (the strategy's ``lose_map``: a new map, or a failure);
- otherwise the initialisation takes the frame (``initialise``).

Frames behind the tracking no longer change (:func:`~playful.ingest.vo.frames.frozen_before`):
their tracks are let go, so memory grows by the poses alone. Nothing here raises for bad video.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from typing import NamedTuple

import cv2
import numpy as np

from playful.ingest.vo.frames import Frame, Observation, State, common, frozen_before
from playful.ingest.vo.initialise import Initialisation
from playful.ingest.vo.lens import LensSampler, lens_fit
from playful.ingest.vo.map import LocalMap
from playful.ingest.vo.options import Thresholds, VOOptions
from playful.ingest.vo.scale import ScalePrior
from playful.ingest.vo.tracker import Tracker
from playful.ingest.vo.track import VOTrack, track_of
from playful.ingest.vo.vision import TwoView, parallax_px

log = logging.getLogger("playful.ingest.vo")

__all__ = ["Odometry"]


class _Posed(NamedTuple):
    """A frame posed on the map: which of its points see landmarks, those landmarks, the inliers."""

    idx: np.ndarray       # (m,) positions in the frame's tracks
    X: np.ndarray         # (m, 3)
    inliers: np.ndarray   # (m,) bool


class Odometry(ABC):
    """Feed grayscale frames in time order with :meth:`add`; :meth:`finish` gives the track."""

    imu = False  # whether rotations come from the IMU (``VOTrack.imu``)

    def __init__(self, camera, options: VOOptions, tracker: Tracker, thresholds: Thresholds):
        self.cam, self.opt, self.tuning, self.th = camera, options, options.tuning, thresholds
        self.tracker = tracker
        self.lens = LensSampler(camera.focal)  # pixel points of a few frame pairs, for the lens check (finish)
        self.frames: list[Frame] = []
        self.segment = 0
        self.failures: list[tuple[float, str]] = []  # (time, why) of each failed frame
        self.state = State.LOST
        self.maps = 0                          # maps started so far; the latest's id
        self.map_first: dict[int, Frame] = {}  # map id -> its first view
        self.map = LocalMap(thresholds.ransac, self.tuning.min_angle_deg, self.landmark_added)
        self.scale = ScalePrior()
        self.initialisation = Initialisation(self)
        self._frozen_to = 0  # frames before this index no longer change (frozen_before)
        self._released = 0   # ... and before this one have let their tracks go

    # ---- public ------------------------------------------------------------------------------

    def add(self, gray: np.ndarray, time: float, kept: bool = True) -> None:
        """Track ``gray`` and take the frame (:meth:`observe`, then :meth:`add_observation`)."""
        self.add_observation(self.observe(gray, time, kept))

    def observe(self, gray: np.ndarray, time: float, kept: bool = True) -> Observation:
        """Track ``gray``: the first half of :meth:`add`, which reads and changes only the tracker
        (and the IMU rotation's origin), so a thread of its own can run it ahead of the state
        machine (``feeder``); observations must be added in the order they were made."""
        if gray.shape != (self.cam.height, self.cam.width):
            raise ValueError(f"VO frame {gray.shape} does not match the camera {self.cam.height}x{self.cam.width}")
        R_imu, R21 = self.rotation_at(float(time))
        ids, pts = self.tracker.track(gray, R21, kept)
        self.lens.offer(ids, pts, R_imu)
        xn = self.cam.normalise(pts)
        return Observation(float(time), ids, xn, self.edge_normals(pts, xn), R_imu)

    def add_observation(self, obs: Observation) -> None:
        """Take the next tracked frame: pose it, and refine and let go of what froze."""
        fr = Frame(obs.time, obs.ids, obs.xn, obs.R_imu, segment=self.segment, index=len(self.frames),
                   normals=obs.normals)
        self.frames.append(fr)
        try:
            self._step(fr)
        except cv2.error as err:  # a degenerate configuration inside OpenCV: treat as a failure
            log.debug("VO frame at %.3f s: %s", fr.time, err)
            self._fail(fr)
        self._settle()

    def finish(self) -> VOTrack:
        """The track of every frame added; ends the odometry (:meth:`close`)."""
        try:
            self.initialisation.expire(force=True)
            residuals = self.finish_adjustments()
        finally:
            self.close()
        # the lens check, after the poses are done: it reads copies of tracked points and BA errors only
        track = track_of(self.frames, self.imu, lens_fit(self.cam, self.lens.pairs, residuals))
        log.info("VO: %d of %d tracked frames valid, %d segments%s", int(track.valid.sum()), len(self.frames),
                 self.segment + 1, " (IMU rotation)" if self.imu else "")
        return track

    def close(self) -> None:
        """Release what the odometry holds (idempotent; call it from the thread that made it)."""

    @property
    def frozen(self) -> int:
        """Frames before this index no longer change, nor are read again but for ``valid`` and ``segment``."""
        return self._frozen_to

    # ---- what each strategy says --------------------------------------------------------------

    @abstractmethod
    def rotation_at(self, time: float) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(camera-to-world rotation relative to the first frame's, rotation since the last observed
        frame) at ``time``, each None where not known."""

    def edge_normals(self, pts: np.ndarray, xn: np.ndarray) -> np.ndarray | None:
        """(n, 2) edge normals of the tracked points in normalised coordinates, where they are used."""
        return None

    @abstractmethod
    def two_view(self, first: Frame, fr: Frame, x1: np.ndarray, x2: np.ndarray, need: float) -> TwoView:
        """``fr`` against the first view of the map being started (``initialise``)."""

    @abstractmethod
    def start_rotation(self, fr: Frame, last: Frame | None) -> np.ndarray:
        """The rotation of a fresh first view ``fr`` (``last``: the latest posed frame, if any)."""

    @abstractmethod
    def go_on_from(self, fr: Frame, shares: list[Frame], waiting: list[Frame]) -> tuple[Frame | None, list[Frame]]:
        """Which of the placed waiting frames ``shares`` (in time order) that share tracks with ``fr``
        an initialisation whose first view's tracks are gone goes on from, and the waiting frames it
        keeps; (None, []) to start again at ``fr``."""

    @abstractmethod
    def pose(self, fr: Frame, X: np.ndarray, x: np.ndarray, prev: Frame | None):
        """(R_wc, C, inlier mask) of ``fr`` from landmarks ``X`` it sees at ``x``; C is None on failure."""

    @abstractmethod
    def lose_map(self, fr: Frame, prev: Frame | None, reason: str) -> None:
        """The map cannot pose ``fr`` (``prev``: the latest valid frame of the segment)."""

    def after_pose(self, fr: Frame) -> None:
        """``fr`` was posed on the map (before the keyframe decision)."""

    def landmark_added(self, track: int, X: np.ndarray) -> None:
        """A landmark of the current map was placed or moved."""

    def released_before(self, frozen: int) -> int:
        """Frames before ``frozen`` no longer change; frames before the index returned may let their tracks go."""
        return frozen

    def segment_failed(self) -> None:
        """A failure ends the segment (the map is still there)."""

    def finish_adjustments(self) -> list[tuple[float, int]] | None:
        """Finish what adjusts poses after tracking; the bundle adjustments' errors for the lens check."""
        return None

    # ---- the state machine --------------------------------------------------------------------

    def _step(self, fr: Frame) -> None:
        if len(fr.ids) < self.tuning.min_tracks:
            self._fail(fr, f"{len(fr.ids)} tracks")
        elif self.state is State.TRACKING:
            self._localise(fr)
        else:
            self.initialisation.step(fr)

    def _fail(self, fr: Frame, reason: str = "") -> None:
        """``fr`` is invalid and the segment ends. Frames waiting for a map end as a timeout would leave
        them: a rotation explained the motion of those it placed (a camera turning on the spot, whose
        map ran out of landmarks, then loses its tracks to a white wall); the others stay invalid."""
        log.debug("VO frame at %.3f s failed: %s", fr.time, reason)
        self.failures.append((fr.time, reason))
        fr.valid = False
        self.initialisation.expire(force=True)
        self.scale.segment_ended()
        self.segment += 1  # poses after a failure are not comparable with those before
        self.segment_failed()
        self.map.reset()
        self.initialisation.clear()
        self.state = State.LOST

    def _settle(self) -> None:
        """Let the tracks of frozen frames go once nothing needs them."""
        held = (self.initialisation.first, self.map.keyframe)
        frozen = self._frozen_to = frozen_before(self.frames, self._frozen_to, held, self.tuning.relocalise_frames)
        frozen = self.released_before(frozen)
        for f in self.frames[self._released:frozen]:
            f.ids = f.xn = f.R_imu = f.normals = None
        self._released = max(self._released, frozen)

    def _prev_valid(self, fr: Frame) -> Frame | None:
        for f in reversed(self.frames):
            if f is not fr and f.valid and f.segment == fr.segment:
                return f
        return None

    # ---- poses on the map ---------------------------------------------------------------------

    def pose_on_map(self, fr: Frame, prev: Frame) -> None:
        """Pose ``fr`` on the map without changing the map (``fr.valid`` says whether it could be)."""
        if isinstance(self._posed(fr, prev), str):
            fr.valid = False

    def _localise(self, fr: Frame) -> None:
        prev = self._prev_valid(fr)
        posed = self._posed(fr, prev)
        if isinstance(posed, str):
            self.lose_map(fr, prev, posed)
        else:
            self._update_map(fr, prev, posed)

    def _posed(self, fr: Frame, prev: Frame | None) -> _Posed | str:
        """Pose ``fr`` on the map's landmarks; why not, where it cannot be."""
        landmarks = self.map.landmarks
        vis = [(j, landmarks[int(i)]) for j, i in enumerate(fr.ids) if int(i) in landmarks]
        if len(vis) < self.th.min_landmarks:
            return f"{len(vis)} landmarks visible"
        idx = np.array([j for j, _ in vis])
        X = np.array([x for _, x in vis])
        R, C, inl = self.pose(fr, X, fr.xn[idx], prev)
        if C is None or inl.sum() < self.th.min_landmarks or inl.mean() < self.tuning.min_inlier_ratio:
            return f"PnP {int(inl.sum())} of {len(inl)} inliers"
        if self._paused(prev, fr, R):
            C = prev.C.copy()
        fr.R, fr.C, fr.valid, fr.quality = R, C, True, float(inl.mean())
        return _Posed(idx, X, inl)

    def _paused(self, prev: Frame | None, fr: Frame, R: np.ndarray) -> bool:
        """Whether the motion since ``prev`` is all rotation (a pause: a zero step)."""
        if prev is None or not prev.valid or prev.segment != fr.segment:
            return False
        ia, ib = common(prev, fr)
        return len(ia) >= self.tuning.min_tracks and \
            parallax_px(prev.xn[ia], fr.xn[ib], R.T @ prev.R, self.th.f) < self.th.pause_px

    def _update_map(self, fr: Frame, prev: Frame | None, posed: _Posed) -> None:
        """After ``fr`` was posed: outliers leave, the priors learn, and maybe a keyframe."""
        idx, X, inl = posed
        for j in idx[~inl]:  # they may come back, re-triangulated from a new anchor
            self.map.drop(int(fr.ids[j]))
        # the map's typical distance, a scale prior for a map that replaces it
        self.scale.depth = float(np.median(np.linalg.norm(X[inl] - fr.C, axis=1)))
        if prev is not None and prev.valid:
            self.scale.record(prev, fr)
        self.after_pose(fr)
        kf = self.map.keyframe
        ia, ib = common(kf, fr)
        par = parallax_px(kf.xn[ia], fr.xn[ib], fr.R.T @ kf.R, self.th.f) if len(ia) else np.inf
        if par > self.th.keyframe_px or inl.sum() < 0.5 * max(self.map.visible, 1) or len(idx) < 0.5 * len(fr.ids):
            self.map.add_keyframe(fr)
