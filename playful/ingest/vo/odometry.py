"""The VO state machine: initialisation, localisation against the map, keyframes, failures.

See ``playful.ingest.vo`` for the method. Constants below are pixels: noise-like
ones (``RANSAC_PX``) at a 240-pixel short side, scaled with the
tracking image; parallax thresholds (``INIT_PX``, ``KEYFRAME_PX``, ``STILL_PX``,
``PAUSE_PX``) at a focal length of ``REFERENCE_FOCAL`` pixels, scaled with the
focal length, so that they stand for the same angle on a wide fisheye.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass

import cv2
import numpy as np

from playful.ingest.vo import compiled
from playful.ingest.vo.lens import LensFit, LensSampler, lens_fit
from playful.ingest.vo.mask import DEFAULT_MASK
from playful.ingest.vo.refine import Refinement, adjust_window, observed_window
from playful.ingest.vo.solvers import (
    bearing,
    centre_known_rotation,
    draw_order,
    in_order,
    ordered,
    pnp,
    project,
    translation_known_rotation,
    triangulate,
)
from playful.ingest.vo.tracker import Tracker

log = logging.getLogger("playful.ingest.vo")

__all__ = ["VOOptions", "VOTrack", "VisualOdometry"]

REFERENCE_FOCAL = 160.0  # px: parallax thresholds below hold for this focal length (90 deg over 320 px)
MIN_TRACKS = 15        # fewer tracked points: failure
MIN_INLIERS = 12       # fewer PnP / two-view inliers: failure
MIN_INLIER_RATIO = 0.3
MIN_LANDMARKS_NO_IMU = 8  # PnP inliers that keep the map without IMU: losing it there is a failure (a new
                          # segment, invalid frames), and the bundle adjustment repairs weaker poses
INIT_PX = 6.0          # compensated parallax (px at 240 px short side) that starts a map (IMU rotation)
INIT_PX_NO_IMU = 10.0  # the same for the essential matrix, which needs a wider baseline
KEYFRAME_PX = 5.0      # compensated parallax to the last keyframe that makes a new one
STILL_PX = 3.0         # no IMU, no map: motion a rotation explains this well is a zero step
PAUSE_PX = 0.15        # compensated median flow below this: the camera did not move
RANSAC_PX = 1.5        # inlier threshold, px at 240 px short side
HOMOGRAPHY_ITERS = 200  # RANSAC draws of the no-IMU rotation test: enough (99.5 %) to find a homography that
                        # explains 40 % of the points (below half, the median parallax is an outlier's anyway);
                        # OpenCV's default 2000 took 5 ms a frame on real video while no map could start
MIN_ANGLE_DEG = 1.0    # triangulation angle for a landmark
E_MIN_POINTS = 30      # common tracks for the essential-matrix rotation (no IMU)
E_AGREE_DEG = 3.0      # ... and its largest disagreement with PnP
MIN_SHARED = 5         # landmarks of a lost map seen again that fix a new map's scale
RELOCALISE_FRAMES = 30  # at most this many frames before a new map's first view are placed on it
INIT_TIMEOUT_S = 3.0   # pending frames of an initialisation that never succeeds become invalid
INIT_EASE_S = 2.0      # no IMU: after this long waiting, the parallax a map needs eases off ...
INIT_EASE_TO = 0.6     # ... to this share of INIT_PX_NO_IMU at the timeout (slow motion over a far scene)
LOCAL_BA_EVERY = 5     # no IMU: every this many localised frames, bundle-adjust the map's latest valid
LOCAL_BA_FRAMES = 20   # frames (at most this many; the oldest LOCAL_BA_HELD stay) and track on from the
LOCAL_BA_HELD = 5      # adjusted poses and landmarks (_local_adjust)


@dataclass(frozen=True)
class VOOptions:
    mask: tuple[float, float, float, float] | None = DEFAULT_MASK
    track_size: int = 240     # short side of the tracking image, pixels
    max_features: int | None = None  # tracked points; None: 120 with IMU rotations, 200 without
    use_imu: bool = True
    seed: int = 0             # RANSAC draws: the VO's own solvers' generators, and the order OpenCV's RANSAC
                              # and USAC see the points in (their own draws ignore any seed): another seed
                              # gives another, equally likely estimate; benchmarks/vo_noise.py judges a
                              # change against that spread. Seed 0 keeps the draws of earlier releases


@dataclass
class VOTrack:
    """Poses of every tracked frame."""

    times: np.ndarray     # (N,) s
    T_wc: np.ndarray      # (N, 4, 4), identity where invalid
    valid: np.ndarray     # (N,) bool
    quality: np.ndarray   # (N,) inlier ratio, NaN where invalid
    segment: np.ndarray   # (N,) int: map id; poses of different segments are not comparable
    imu: bool = False
    lens: LensFit | None = None  # how well the camera model fits the tracked points (``lens``)

    def at(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(T_wc, valid, quality, segment) at kept-frame ``times`` (each a tracked frame's time).

        Poses of different segments are not comparable: an action must not span two
        (``actions.compute_actions`` takes the segments). ``segment`` numbers the segments
        of these frames 0, 1, ... in time order; -1 where invalid.
        """
        times = np.asarray(times, dtype=np.float64)
        M = len(times)
        T = np.tile(np.eye(4), (M, 1, 1))
        valid = np.zeros(M, dtype=bool)
        quality = np.full(M, np.nan)
        segment = np.full(M, -1, dtype=np.int64)
        if not len(self.times):
            return T, valid, quality, segment
        k = np.clip(np.searchsorted(self.times, times - 1e-6), 0, len(self.times) - 1)
        hit = np.abs(self.times[k] - times) <= 1e-6
        valid = hit & self.valid[k]
        T[valid] = self.T_wc[k[valid]]
        quality[valid] = self.quality[k[valid]]
        segment[valid] = np.unique(self.segment[k[valid]], return_inverse=True)[1]  # ids grow with time
        return T, valid, quality, segment


@dataclass(frozen=True)
class Observation:
    """One tracked frame, as :meth:`VisualOdometry.observe` hands it to the state machine."""

    time: float
    ids: np.ndarray                # (n,) track ids
    xn: np.ndarray                 # (n, 2) normalised image points
    normals: np.ndarray | None     # (n, 2) edge normals, normalised, zero off edges (no IMU)
    R_imu: np.ndarray | None       # camera-to-world from the IMU, relative to the first frame's


@dataclass(slots=True)  # one per tracked frame, for the whole recording
class _Frame:
    time: float
    ids: np.ndarray
    xn: np.ndarray                 # (n, 2) normalised
    R_imu: np.ndarray | None       # camera-to-world from the IMU (relative to the first frame)
    R: np.ndarray | None = None    # estimated camera-to-world
    C: np.ndarray | None = None    # camera centre
    valid: bool = False
    quality: float = float("nan")
    segment: int = 0
    R_rel: np.ndarray | None = None  # a waiting frame's rotation from the map's first view (no IMU)
    par: tuple | None = None         # (first view, compensated parallax to it, px) of a waiting frame
    index: int = -1                  # position in VisualOdometry.frames
    normals: np.ndarray | None = None  # (n, 2) edge normals in normalised coordinates, zero off edges (no IMU)


@dataclass
class _Anchor:
    xn: np.ndarray  # (2,) first keyframe observation
    R: np.ndarray
    C: np.ndarray
    angle: float = 0.0  # triangulation angle of the current landmark, degrees


class VisualOdometry:
    """Feed grayscale frames in time order with :meth:`add`; :meth:`finish` gives the track.

    Without IMU it holds numpy's BLAS at one thread until :meth:`finish` or :meth:`close`."""

    def __init__(self, camera, options: VOOptions = VOOptions(),
                 imu_rotation: Callable[[float], np.ndarray | None] | None = None):
        self.cam = camera
        self.opt = options
        self.imu = imu_rotation if options.use_imu else None
        s = min(camera.width, camera.height) / 240.0  # pixel noise scales with the image ...
        self.f = camera.focal
        g = self.f / REFERENCE_FOCAL  # ... parallax (an angle) with the focal length
        self.px = 1.0 / self.f  # one pixel in normalised units
        self.init_px = (INIT_PX if self.imu is not None else INIT_PX_NO_IMU) * g
        self.kf_px, self.pause_px, self.still_px = KEYFRAME_PX * g, PAUSE_PX * g, STILL_PX * g
        self.ransac = RANSAC_PX * s * self.px
        self.min_landmarks = MIN_INLIERS if self.imu is not None else MIN_LANDMARKS_NO_IMU
        self.tracker = Tracker.for_vo(camera, options.mask, self.imu is not None, options.max_features)
        self.lens = LensSampler(self.f)  # pixel points of a few frame pairs, for the lens check (finish)
        self.frames: list[_Frame] = []
        self.R0_imu_inv = None
        self._last_R_imu: np.ndarray | None = None  # of the latest observed frame
        self.segment = 0
        self._reset_map()
        self.failures: list[tuple[float, str]] = []
        self.old_landmarks: dict[int, np.ndarray] = {}
        self.old_depth: float | None = None
        self.last_depth: float | None = None
        self.maps = 0
        self.speeds: list[float] = []  # |dC| / dt of valid steps of the current segment
        self.last_speed = 1.0
        self.points: dict[tuple[int, int], np.ndarray] = {}  # (map, track id) -> latest landmark (no IMU:
                                                              # the refinement's, which prunes it)
        self.map_first: dict[int, _Frame] = {}  # map -> its first view
        self.refinement = None if self.imu is not None else Refinement(
            self.frames, self.points, self.map_first, self.f, MIN_INLIERS)
        self._compiled: bool | None = None  # see compiled_solvers
        # without IMU, one BLAS thread until close(): the bundle adjustments' products are small and
        # more threads spin between them (replaying the benchmark's 18 recordings: the same wall time,
        # 20 % less CPU), and the count must not change while two threads adjust (refine.adjust_window).
        # Set here and restored in close(), both in the thread that owns this VO: threadpoolctl lets
        # only one thread set OpenBLAS's limit
        self._blas = ExitStack()
        if self.refinement is not None:
            from threadpoolctl import threadpool_limits

            self._blas.enter_context(threadpool_limits(1, user_api="blas"))
        self._frozen_to = 0  # frames before this index no longer change (_frozen)
        self._since_local = 0  # frames localised since the last local bundle adjustment
        self._released = 0   # ... and before this one have let their tracks go

    # ---- public ------------------------------------------------------------------

    def add(self, gray: np.ndarray, time: float, kept: bool = True) -> None:
        """Track ``gray`` and take the frame (:meth:`observe`, then :meth:`add_observation`)."""
        self.add_observation(self.observe(gray, time, kept))

    def observe(self, gray: np.ndarray, time: float, kept: bool = True) -> Observation:
        """Track ``gray``: the first half of :meth:`add`, which reads and changes only the tracker
        (and the IMU rotation's origin), so a thread of its own can run it ahead of the state
        machine (``feeder``); observations must be added in the order they were made."""
        if gray.shape != (self.cam.height, self.cam.width):
            raise ValueError(f"VO frame {gray.shape} does not match the camera {self.cam.height}x{self.cam.width}")
        R_imu = None
        if self.imu is not None:
            R = self.imu(float(time))
            if R is not None:
                if self.R0_imu_inv is None:
                    self.R0_imu_inv = R.T
                R_imu = self.R0_imu_inv @ R
        last, self._last_R_imu = self._last_R_imu, R_imu
        ids, pts = self.tracker.track(gray, None if R_imu is None or last is None else R_imu.T @ last, kept)
        self.lens.offer(ids, pts, R_imu)
        xn = self.cam.normalise(pts)
        normals = self._normalised_normals(pts, xn, self.tracker.normals) if self.tracker.edges else None
        return Observation(float(time), ids, xn, normals, R_imu)

    def add_observation(self, obs: Observation) -> None:
        """Take the next tracked frame: pose it, and refine and let go of what froze."""
        fr = _Frame(obs.time, obs.ids, obs.xn, obs.R_imu, segment=self.segment, index=len(self.frames),
                    normals=obs.normals)
        self.frames.append(fr)
        try:
            self._step(fr)
        except cv2.error as err:  # a degenerate configuration inside OpenCV: treat as a failure
            log.debug("VO frame at %.3f s: %s", fr.time, err)
            self._fail(fr)
        self._settle()

    def finish(self) -> VOTrack:
        try:
            self._expire_pending(force=True)
            if self.refinement is not None:
                self.refinement.finish()
        finally:
            self.close()
        n = len(self.frames)
        T = np.tile(np.eye(4), (n, 1, 1))
        valid = np.zeros(n, bool)
        quality = np.full(n, np.nan)
        for i, fr in enumerate(self.frames):
            if fr.valid:
                T[i, :3, :3], T[i, :3, 3] = fr.R, fr.C
                valid[i], quality[i] = True, fr.quality
        # the lens check, after the poses are done: it reads copies of tracked points and BA errors only
        fit = lens_fit(self.cam, self.lens.pairs, None if self.refinement is None else self.refinement.residuals)
        track = VOTrack(np.array([f.time for f in self.frames]), T, valid, quality,
                        np.array([f.segment for f in self.frames], dtype=np.int64), self.imu is not None, fit)
        log.info("VO: %d of %d tracked frames valid, %d segments%s", int(valid.sum()), n, self.segment + 1,
                 " (IMU rotation)" if self.imu is not None else "")
        return track

    def close(self) -> None:
        """End the refinement's thread, if any, and give BLAS its threads back (:meth:`finish` does;
        idempotent; call it from the thread that made this VO)."""
        if self.refinement is not None:
            self.refinement.close()
        self._blas.close()

    @property
    def compiled_solvers(self) -> bool:
        """Without IMU, whether the solvers' inner loops run in numba's kernels (where they can be
        used): decided once for the whole recording, at the first frame that needs them, in the thread
        that poses frames (numba's import then overlaps decoding instead of holding up its start).
        With IMU numba is never imported, and its solver runs in numpy."""
        if self._compiled is None:
            self._compiled = self.imu is None and compiled.kernels() is not None
        return self._compiled

    def _frozen(self) -> int:
        """Frames before this index can no longer change, and the state machine reads only their
        ``valid`` and ``segment`` again. It changes or reads the poses and tracks of the first view
        and the waiting frames of an initialisation, the last keyframe, the latest valid frame, and
        up to ``RELOCALISE_FRAMES`` frames before a new map's first view (which is one of those or
        a later frame)."""
        n = len(self.frames)
        bound = min([n] + [f.index for f in (self.init_frame, self.kf) if f is not None])
        # the latest valid frame, looked for among the last few only (a long failure would make this
        # scan, at every frame, quadratic in its length): nothing more freezes until frames are valid again
        j, stop = n - 1, max(self._frozen_to, n - 1 - 4 * RELOCALISE_FRAMES)
        while j >= stop and not self.frames[j].valid:
            j -= 1
        if j < stop:
            return self._frozen_to
        return max(self._frozen_to, min(bound, j) - RELOCALISE_FRAMES - 1)

    def _settle(self) -> None:
        """Hand the frozen frames to the refinement (no IMU), and let their tracks go once nothing
        needs them: memory then grows by the poses alone (under 1 kB a tracked frame, against 4-6 kB
        with every frame's tracks; benchmarks/vo.py's 640x480 recordings)."""
        frozen = self._frozen_to = self._frozen()
        if self.refinement is not None:
            self.refinement.advance(frozen)
            frozen = self.refinement.released
        for f in self.frames[self._released:frozen]:
            f.ids = f.xn = f.R_imu = f.normals = None
        self._released = max(self._released, frozen)

    def _normalised_normals(self, pts: np.ndarray, xn: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Edge normals (pixels) as normalised coordinates see them: across the image of the edge's
        tangent, a pixel along it undistorted (a fisheye lens turns directions)."""
        out = np.zeros_like(xn)
        on = np.flatnonzero(np.any(normals != 0, axis=1))
        if len(on):
            tangent = self.cam.normalise(pts[on] + np.stack([-normals[on, 1], normals[on, 0]], 1)) - xn[on]
            tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
            out[on] = np.stack([tangent[:, 1], -tangent[:, 0]], 1)
        return out

    # ---- state machine -----------------------------------------------------------

    def _reset_map(self) -> None:
        self.landmarks: dict[int, np.ndarray] = {}
        self.anchors: dict[int, _Anchor] = {}
        self.init_frame: _Frame | None = None
        self.pending: list[_Frame] = []
        self.kf: _Frame | None = None
        self.kf_visible = 0

    def _fail(self, fr: _Frame, reason: str = "") -> None:
        log.debug("VO frame at %.3f s failed: %s", fr.time, reason)
        self.failures.append((fr.time, reason))
        fr.valid = False
        # frames waiting for a map end as a timeout would leave them: a rotation explained the motion
        # of those it placed, a zero step (a camera turning on the spot, whose map ran out of
        # landmarks, then loses its tracks to a white wall); the others stay invalid
        self._expire_pending(force=True)
        if self.speeds:
            self.last_speed = self._speed_guess()
        self.speeds = []
        self.segment += 1  # poses after a failure are not comparable with those before
        if self.imu is None and self.landmarks:
            # ... except in scale, which actions are normalised by per recording: the next map
            # takes it from landmarks seen again or the scene's distance, as a replaced map does
            self.old_landmarks, self.old_depth = self.landmarks, self.last_depth
        self._reset_map()

    def _expire_pending(self, force: bool = False) -> None:
        if self.init_frame is None:
            return
        if force or (self.frames[-1].time - self.init_frame.time > INIT_TIMEOUT_S):
            # rotation-only frames (valid, zero step) stay; frames that waited for a solution become
            # rotation-only too when a rotation explained their motion to within INIT_PX (no map was
            # ever possible: too little translation), else they stay invalid
            k = self.init_frame
            for p in self.pending:
                if not p.valid and p.R_rel is not None and k.valid:
                    p.R, p.C, p.valid, p.quality = k.R @ p.R_rel.T, k.C.copy(), True, 0.0
            # on a timeout the latest placed waiting frame becomes the first view: a fresh one at the
            # next frame would be a zero step into it by construction, even when the camera moves
            roll = None if force else next((p for p in reversed(self.pending)
                                            if p.valid and p.segment == self.segment), None)
            self.init_frame, self.pending = roll, []

    def _step(self, fr: _Frame) -> None:
        if len(fr.ids) < MIN_TRACKS:
            self._fail(fr, f"{len(fr.ids)} tracks")
            return
        if self.kf is None:
            self._initialise(fr)
        else:
            self._localise(fr)

    @staticmethod
    def _common(a: _Frame, b: _Frame) -> tuple[np.ndarray, np.ndarray]:
        _, ia, ib = np.intersect1d(a.ids, b.ids, assume_unique=True, return_indices=True)
        return ia, ib

    def _parallax_px(self, x1: np.ndarray, x2: np.ndarray, R21: np.ndarray) -> float:
        """Median |x2 - proj(R21 x1)| in pixels: image motion not explained by rotation."""
        y = bearing(x1) @ R21.T
        with np.errstate(divide="ignore", invalid="ignore"):
            p = y[:, :2] / y[:, 2:3]
        d = np.linalg.norm(p - x2, axis=1)
        d = d[np.isfinite(d)]
        return float(np.median(d)) * self.f if len(d) else 0.0

    # ---- initialisation ----------------------------------------------------------

    def _start(self, fr: _Frame) -> None:
        """``fr`` becomes the first view of a new map, at the last known centre (or the origin).

        Within a segment this continues the trajectory; after a failure it starts a
        new segment's coordinates (rotation from the IMU, else the last one).
        """
        last = next((f for f in reversed(self.frames) if f.valid and f is not fr), None)
        fr.C = last.C.copy() if last is not None else np.zeros(3)
        fr.R = fr.R_imu if fr.R_imu is not None else (last.R.copy() if last is not None else np.eye(3))
        fr.valid, fr.quality = True, 0.0
        self.init_frame, self.pending = fr, []

    def _parallax_needed(self, waited: float) -> float:
        """Compensated parallax (px) a map without IMU starts on, after ``waited`` s of waiting:
        ``INIT_PX_NO_IMU``, easing after ``INIT_EASE_S`` to ``INIT_EASE_TO`` of it at the timeout. A
        drone drifting over a far landscape (karma.mp4 at 10 frames a second) never reached the full
        parallax before the timeout, and each restart threw the baseline away; the synthetic sets
        (10 and 30 fps, tuning and holdout) measured the same with the easing as without."""
        if waited <= INIT_EASE_S:
            return self.init_px
        eased = (waited - INIT_EASE_S) / (INIT_TIMEOUT_S - INIT_EASE_S)
        return self.init_px * max(INIT_EASE_TO, 1.0 - (1.0 - INIT_EASE_TO) * eased)

    def _rotation_only(self, fr: _Frame, R21: np.ndarray, support: float) -> None:
        """No parallax yet: the frame keeps the first view's centre (a zero step) and turns by R21."""
        k = self.init_frame
        if k.valid:
            fr.R, fr.C, fr.valid, fr.quality = k.R @ R21.T, k.C.copy(), True, support
            self.pending.append(fr)
        else:
            self._wait(fr)

    def _initialise(self, fr: _Frame) -> None:
        if self.init_frame is None:
            self._start(fr)
            return
        k = self.init_frame
        ia, ib = self._common(k, fr)
        if len(ia) < MIN_TRACKS:  # the first frame's tracks are gone: start again
            pending = list(self.pending)
            self._expire_pending(force=True)
            shares = [q for q in pending if q.valid and q.segment == fr.segment
                      and len(self._common(q, fr)[0]) >= MIN_TRACKS]
            if fr.R_imu is None:
                # without IMU, from the latest waiting frame a rotation placed that still shares tracks
                # with this one: a fresh first view here would keep the last rotation, not this frame's
                roll, after = (shares[-1] if shares else None), []
            else:
                # with IMU, from the earliest such frame: the longest baseline, and the frames after it,
                # which a rotation gave zero steps while the first view's tracks died out (the camera
                # may have started to move), get poses on the new map instead
                roll = shares[0] if shares else None
                after = pending[pending.index(roll) + 1:] if roll is not None else []
            if roll is None:
                self._start(fr)
                return
            self.init_frame, self.pending = roll, after
            self._initialise(fr)
            return
        x1, x2 = k.xn[ia], fr.xn[ib]
        support = len(ia) / max(len(fr.ids), 1)
        imu = k.R_imu is not None and fr.R_imu is not None
        if imu:
            R21 = fr.R_imu.T @ k.R_imu  # X2 = R21 X1 + t21
            fr.par = (k, self._parallax_px(x1, x2, R21))
            if fr.par[1] < self.init_px:
                self._rotation_only(fr, R21, support)
                return
            t21, inl = translation_known_rotation(x1, x2, R21, self.ransac, self.opt.seed)
        else:
            # without IMU a frame is called rotation-only (a zero step) only when a pure rotation
            # explains its motion to within STILL_PX; otherwise it waits for the map (and PnP)
            raw = float(np.median(np.linalg.norm(x2 - x1, axis=1))) * self.f
            need = self._parallax_needed(fr.time - k.time)
            if raw < self.pause_px:  # no image motion at all
                self._rotation_only(fr, np.eye(3), support)
                return
            order = draw_order(len(x1), self.opt.seed)  # only hm's count is used: no need to put it back
            H, hm = cv2.findHomography(*ordered(order, x1, x2), cv2.RANSAC, self.ransac, maxIters=HOMOGRAPHY_ITERS)
            if H is not None and hm is not None and hm.sum() >= MIN_INLIERS:
                H = H if np.linalg.det(H) > 0 else -H  # a homography's scale has either sign
                U, _, Vt = np.linalg.svd(H)
                Rh = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt  # the nearest rotation
                par = self._parallax_px(x1, x2, Rh)
                if par < self.still_px:
                    self._rotation_only(fr, Rh, support)
                    return
                fr.R_rel = Rh if par < need else None
            if raw < need or fr.R_rel is not None:
                # a rotation that explains the motion to within INIT_PX leaves the essential matrix
                # near-degenerate: its rotation and direction are then noise, and so would the map be
                self._wait(fr)
                return
            E, m = self._essential(x1, x2, cv2.RANSAC)
            if E is None or E.shape != (3, 3):
                self._wait(fr)
                return
            _, R21, t21, m2 = cv2.recoverPose(E, x1, x2, np.eye(3), mask=m.copy())
            inl = m2.ravel() > 0
            t21 = t21.ravel()
            if self._parallax_px(x1[inl], x2[inl], R21) < need if inl.sum() else True:
                self._wait(fr)
                return
        if t21 is None or inl.sum() < MIN_INLIERS:
            self._wait(fr)
            return
        # poses: the map starts where the last one ended (or at the origin)
        last = next((f for f in reversed(self.frames[:-1]) if f.valid and f is not k), None)
        if k.valid:
            C1, R1 = k.C, k.R
        else:
            C1 = last.C.copy() if last is not None else np.zeros(3)
            R1 = k.R_imu if imu else (last.R.copy() if last is not None else np.eye(3))
        first_map = not self.speeds and self.last_speed == 1.0 and self.segment == 0 and not self.maps
        baseline = 1.0 if first_map else max(self._speed_guess() * self._moving_time(k, fr), 1e-9)
        self.maps += 1
        R2 = R1 @ R21.T
        C2 = C1 - baseline * (R2 @ t21)
        k.R, k.C = R1, C1
        fr.R, fr.C = R2, C2
        d1, d2 = bearing(x1[inl]) @ R1.T, bearing(x2[inl]) @ R2.T
        X, s, u, ang = triangulate(C1, d1, C2, d2)
        good = (s > 0) & (u > 0) & (ang > MIN_ANGLE_DEG * 0.5)
        if good.sum() < MIN_INLIERS:
            self._wait(fr)
            return
        ids = fr.ids[ib][inl]
        if not first_map:  # carry the scale over from the map that was lost, where possible
            f = self._scale_from_old_map(ids[good], X[good], C1)
            if f is not None:
                X = C1 + (X - C1) * f
                C2 = C1 + (C2 - C1) * f
                fr.C = C2
        for j in np.flatnonzero(good):
            self._landmark(int(ids[j]), X[j])
        for j, i in enumerate(ia):
            self.anchors[int(k.ids[i])] = _Anchor(k.xn[i], R1, C1, 0.0)
        for j in np.flatnonzero(good):
            self.anchors[int(ids[j])].angle = float(ang[j])
        k.valid, k.quality = True, float(inl.mean())
        fr.valid, fr.quality = True, float(inl.mean())
        self.kf, self.kf_visible = fr, int(good.sum())
        self.map_first[self.maps] = k
        self._anchor_new(fr)
        pending, self.pending, self.init_frame = self.pending, [], None
        prev = k
        for p in pending:  # frames between the two views: PnP on the new map
            before = (p.R, p.C, p.valid, p.quality)
            self._localise(p, keyframes=False, prev=prev)
            if not p.valid and before[2]:  # a rotation placed it: that pose stands, moved along the
                p.R, p.C, p.valid, p.quality = before  # baseline as far as its parallax says (IMU)
                if (p.par is not None and p.par[0] is k and fr.par is not None and fr.par[0] is k
                        and p.par[1] > self.still_px):
                    p.C = k.C + min(p.par[1] / fr.par[1], 1.0) * (fr.C - k.C)
            if p.valid:
                prev = p
        self._relocalise_before(k, pending)
        self._record_speed(prev, fr)

    def _relocalise_before(self, k: _Frame, pending: list[_Frame]) -> None:
        """Frames just before a new map's first view ``k`` that keep its centre (zero steps a
        rotation gave them: the camera may have started to move while an earlier first view's tracks
        died out, or before a timeout) and see the new map: their poses by PnP on it, the map shifted
        so that the earliest of them keeps its centre (a zero step into it, none after)."""
        i = next((j for j in range(len(self.frames) - 1, -1, -1) if self.frames[j] is k), None)
        if i is None or k.C is None:
            return
        run, nxt = [], k
        try:
            for f in reversed(self.frames[max(0, i - RELOCALISE_FRAMES):i]):
                if not (f.valid and f.segment == k.segment and f.C is not None and np.array_equal(f.C, k.C)):
                    break
                saved = (f.R, f.C, f.valid, f.quality)
                self._localise(f, keyframes=False, prev=nxt)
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
            return
        if not run:
            return
        first, C0 = run[-1][0], run[-1][1][1]
        o = C0 - first.C
        for f in [r for r, _ in run] + [k, self.kf] + [p for p in pending if p.valid]:
            f.C = f.C + o
        for t in list(self.landmarks):
            self._landmark(t, self.landmarks[t] + o)
        for a in self.anchors.values():
            a.C = a.C + o
        self.map_first[self.maps] = first  # the bundle adjustment links the maps there

    def _moving_time(self, k: _Frame, fr: _Frame) -> float:
        """How long the camera moved between the first view ``k`` and ``fr``, for the speed prior of a
        new map's baseline: the whole interval, unless the waiting frames' parallax to ``k`` says that
        the camera stood still for part of it (parallax grows with the distance from ``k``: from the
        latest frame at no more than half of ``fr``'s, extrapolated back to zero)."""
        dt = fr.time - k.time
        if fr.par is None or fr.par[0] is not k or fr.par[1] <= 0:
            return dt
        P = fr.par[1]
        a = next((p for p in reversed(self.pending) if p.par is not None and p.par[0] is k
                  and p.par[1] <= 0.5 * P), None)
        if a is None:
            return dt
        return float(np.clip((fr.time - a.time) * P / max(P - a.par[1], 1e-9), 0.0, dt))

    def _wait(self, fr: _Frame) -> None:
        self.pending.append(fr)
        self._expire_pending()

    # ---- tracking against the map ------------------------------------------------

    def _localise(self, fr: _Frame, keyframes: bool = True, prev: _Frame | None = None) -> None:
        prev = prev if prev is not None else self._prev_valid(fr)
        vis = [(j, self.landmarks[int(i)]) for j, i in enumerate(fr.ids) if int(i) in self.landmarks]
        # well-triangulated landmarks only, when there are enough: short-baseline depths are noisy
        if len(vis) < self.min_landmarks:
            if keyframes:
                self._lost_map(fr, prev, f"{len(vis)} landmarks visible")
            else:
                fr.valid = False
            return
        idx = np.array([j for j, _ in vis])
        X = np.array([x for _, x in vis])
        x = fr.xn[idx]
        if fr.R_imu is not None and self.kf is not None and self.kf.R_imu is not None:
            R = fr.R_imu
            C, inl = centre_known_rotation(R, X, x, self.ransac, self.opt.seed)
        else:
            R, C, inl = pnp(X, x, prev, self.ransac, self.opt.seed)
            if C is not None:
                R, C, inl = self._refine_rotation(fr, R, C, inl, X, x)
        if C is None or inl.sum() < self.min_landmarks or inl.mean() < MIN_INLIER_RATIO:
            if keyframes:
                self._lost_map(fr, prev, f"PnP {int(inl.sum())} of {len(inl)} inliers")
            else:
                fr.valid = False
            return
        # a pause: motion since the previous frame is all rotation
        if prev is not None and prev.valid and prev.segment == fr.segment:
            ia, ib = self._common(prev, fr)
            if len(ia) >= MIN_TRACKS:
                R21 = R.T @ prev.R
                if self._parallax_px(prev.xn[ia], fr.xn[ib], R21) < self.pause_px:
                    C = prev.C.copy()
        fr.R, fr.C, fr.valid, fr.quality = R, C, True, float(inl.mean())
        if keyframes:  # outliers leave the map (a drifting track, a moving object); they may come back
            for j in idx[~inl]:  # re-triangulated from a new anchor
                self.landmarks.pop(int(fr.ids[j]), None)
                self.anchors.pop(int(fr.ids[j]), None)
        if keyframes:  # the map's typical distance, a scale prior for a map that replaces it
            self.last_depth = float(np.median(np.linalg.norm(X[inl] - C, axis=1)))
        if not keyframes:
            return
        if prev is not None and prev.valid:
            self._record_speed(prev, fr)
        if self.refinement is not None:
            self._since_local += 1
            if self._since_local >= LOCAL_BA_EVERY:
                self._since_local = 0
                self._local_adjust(fr)
        ia, ib = self._common(self.kf, fr)
        par = self._parallax_px(self.kf.xn[ia], fr.xn[ib], fr.R.T @ self.kf.R) if len(ia) else np.inf
        if par > self.kf_px or inl.sum() < 0.5 * max(self.kf_visible, 1) or len(vis) < 0.5 * len(fr.ids):
            self._keyframe(fr)

    def _local_adjust(self, fr: _Frame) -> None:
        """Without IMU: bundle-adjust the latest valid frames of the map, up to ``fr``, with its
        landmarks, and track on from the adjusted poses and points.

        The refinement's windows come too late for tracking: in a blank room the per-frame solvers
        drift into turning while the camera walks sideways, PnP on landmarks triangulated from those
        poses drifts on, and a window adjusted over seconds of that stays in the wrong minimum
        (holdout push set 10 office: a cost of 2500 against 1060 started from the truth). Adjusted
        from half a second of drift, the poses still come back. (On the refinement's thread, taken
        up a few frames later, it lost most of its gain and saved no time: the cores are busy.)"""
        lo = max(self._frozen_to, self.map_first[self.maps].index)  # frozen frames stay as they are
        frames = [f for f in self.frames[lo:fr.index + 1] if f.valid and f.segment == fr.segment]
        frames = frames[-LOCAL_BA_FRAMES:]
        if len(frames) <= LOCAL_BA_HELD + 2:
            return
        points = {(self.maps, t): x for t, x in self.landmarks.items()}
        w = observed_window(frames, [(self.maps,)] * len(frames), points, LOCAL_BA_HELD, MIN_INLIERS)
        out = None if w is None else adjust_window(w, w.X, self.f, MIN_INLIERS)
        if out is None:
            return
        R, C, X = out
        for f, Ri, Ci in zip(frames, R, C):
            f.R[...], f.C[...] = Ri, Ci  # in place: the anchors of their tracks hold these arrays
        for (_, t), x in zip(w.keys, X):
            self._landmark(t, x)

    def _refine_rotation(self, fr, R, C, inl, X, x):
        """Without IMU: PnP rotations couple with landmark depth errors (0.5 deg per frame on the
        synthetic world); the essential matrix to the last keyframe from all common tracks
        (``cv2.USAC_ACCURATE``: RANSAC with local optimisation) is about 5x closer. Its rotation is
        taken when it agrees with PnP within ``E_AGREE_DEG`` (which rejects the wrong
        decompositions of a near-zero baseline), then the centre is solved for that rotation."""
        ref = self.kf
        if ref is None or ref is fr or ref.R is None:
            return R, C, inl
        ia, ib = self._common(ref, fr)
        if len(ia) < E_MIN_POINTS:
            return R, C, inl
        x1, x2 = ref.xn[ia], fr.xn[ib]
        E, m = self._essential(x1, x2, cv2.USAC_ACCURATE)
        if E is None or E.shape != (3, 3):
            return R, C, inl
        # E gives two rotations, the second turned 180 deg about the baseline: only the one nearer
        # PnP's can agree with it (choosing by cheirality, cv2.recoverPose, cost as much as the rest)
        candidates = [ref.R @ R21.T for R21 in cv2.decomposeEssentialMat(E)[:2]]
        off = [np.degrees(np.arccos(np.clip((np.trace(Rc.T @ R) - 1) / 2, -1, 1))) for Rc in candidates]
        if min(off) > E_AGREE_DEG:
            return R, C, inl
        R_e = candidates[int(np.argmin(off))]
        C_e, inl_e = centre_known_rotation(R_e, X, x, self.ransac, self.opt.seed, self.compiled_solvers)
        if C_e is None or inl_e.sum() < 0.8 * inl.sum():
            return R, C, inl
        return R_e, C_e, inl_e

    def _essential(self, x1: np.ndarray, x2: np.ndarray, method: int):
        """cv2.findEssentialMat on normalised points, given in the seed's order (``draw_order``);
        its inlier mask comes back in the caller's order."""
        order = draw_order(len(x1), self.opt.seed)
        E, m = cv2.findEssentialMat(*ordered(order, x1, x2), np.eye(3), method=method, prob=0.999,
                                    threshold=self.ransac)
        return E, in_order(m, order)

    def _lost_map(self, fr: _Frame, prev: _Frame | None, reason: str) -> None:
        """Too few landmarks: with IMU rotation and a valid previous frame, start a new map from
        here in the same segment (the centre carries over); otherwise a failure."""
        if fr.R_imu is not None and prev is not None and prev.valid and prev is self.frames[-2]:
            log.debug("VO frame at %.3f s: new map (%s); speed guess %.3g", fr.time, reason, self._speed_guess())
            if self.speeds:
                self.last_speed = self._speed_guess()
            self.old_landmarks = self.landmarks
            self.old_depth = self.last_depth
            self.landmarks, self.anchors, self.kf, self.kf_visible = {}, {}, None, 0
            # the new map's first view is the last posed frame, not this one: a first view here
            # would keep the previous centre, a zero step while the camera moves; this frame waits
            # (a rotation-only step, or a pose on the new map once it starts)
            self.init_frame, self.pending = prev, []
            self._initialise(fr)
            return
        self._fail(fr, reason)

    def _scale_from_old_map(self, ids: np.ndarray, X: np.ndarray, C1: np.ndarray) -> float | None:
        """Factor that brings a new map to the old one's scale: landmarks of both (median depth
        ratio from the shared first view), else the old map's median landmark distance; None when
        there was no old map (then the speed guess stands)."""
        old, depth = self.old_landmarks, self.old_depth
        self.old_landmarks, self.old_depth = {}, None
        shared = [(old[int(i)], X[j]) for j, i in enumerate(ids) if int(i) in old]
        new_d = np.linalg.norm(X - C1, axis=1)
        if len(shared) >= MIN_SHARED:
            r = [np.linalg.norm(a - C1) / max(np.linalg.norm(b - C1), 1e-12) for a, b in shared]
            log.debug("new map scaled by %.3g from %d landmarks of the lost one", np.median(r), len(shared))
            return float(np.median(r))
        if depth is not None and len(new_d):
            # two weak priors: the speed before (the baseline already assumed it) and the distance of
            # the scene; a room has near and far parts, walking speed changes: split the difference
            f = float(np.sqrt(depth / max(np.median(new_d), 1e-12)))
            log.debug("new map scaled by %.3g (geometric mean of the speed and distance priors)", f)
            return f
        return None

    def _speed_guess(self) -> float:
        """A typical moving speed of this segment, for the baseline of a new map."""
        v = np.asarray(self.speeds[-100:])
        v = v[v > 0]
        return float(np.percentile(v, 75)) if len(v) else self.last_speed

    def _prev_valid(self, fr: _Frame) -> _Frame | None:
        for f in reversed(self.frames):
            if f is not fr and f.valid and f.segment == fr.segment:
                return f
        return None

    def _record_speed(self, a: _Frame, b: _Frame) -> None:
        dt = b.time - a.time
        if dt > 0 and a.valid and b.valid:
            v = float(np.linalg.norm(b.C - a.C)) / dt
            if v > 0:
                self.speeds.append(v)
                self.speeds = self.speeds[-200:]

    # ---- mapping -----------------------------------------------------------------

    def _landmark(self, track: int, X: np.ndarray) -> None:
        """A landmark of the current map, for tracking and (no IMU) for the refinement."""
        self.landmarks[track] = X
        if self.refinement is not None:
            self.points[(self.maps, track)] = X.copy()  # not a view: it would hold the whole triangulation

    def _anchor_new(self, fr: _Frame) -> None:
        for j, i in enumerate(fr.ids):
            if int(i) not in self.anchors:
                self.anchors[int(i)] = _Anchor(fr.xn[j], fr.R, fr.C, 0.0)

    def _keyframe(self, fr: _Frame) -> None:
        """Triangulate every track from its first keyframe observation; keep the widest angle."""
        live = set(int(i) for i in fr.ids)
        for gone in [i for i in self.anchors if i not in live]:
            del self.anchors[gone]
            self.landmarks.pop(gone, None)
        js = [j for j, i in enumerate(fr.ids) if int(i) in self.anchors]
        if js:
            js = np.array(js)
            anc = [self.anchors[int(fr.ids[j])] for j in js]
            C1 = np.array([a.C for a in anc])
            d1 = np.einsum("nij,nj->ni", np.array([a.R for a in anc]), bearing(np.array([a.xn for a in anc])))
            d2 = bearing(fr.xn[js]) @ fr.R.T
            X, s, u, ang = triangulate(C1, d1, fr.C[None, :], d2)
            p2, z2 = project(fr.R, fr.C, X)
            err2 = np.linalg.norm(p2 - fr.xn[js], axis=1)
            ok = (s > 0) & (u > 0) & (ang >= MIN_ANGLE_DEG) & (err2 < self.ransac) & (z2 > 0)
            for n, j in enumerate(js):
                a = anc[n]
                if ok[n] and ang[n] > a.angle:
                    self._landmark(int(fr.ids[j]), X[n])
                    a.angle = float(ang[n])
        self._anchor_new(fr)
        self.kf = fr
        self.kf_visible = sum(1 for i in fr.ids if int(i) in self.landmarks)
