"""Does the camera model fit? A diagnostic of the VO's lens (``--calib``), computed beside the poses.

While tracking, :class:`LensSampler` keeps the pixel points of a few pairs of tracked frames
(``MAX_PAIRS`` at most, spread over the recording; a pair's second frame is the first whose
shared points moved ``PAIR_PX`` from the first's). :func:`lens_fit` reads each pair twice,
through the given model and through the other one with the same focal length and centre (a
fisheye calibration against an undistorted pinhole, a pinhole one against an equidistant
fisheye), and measures each reading's epipolar error as an angle (radians x focal length: "px"
at the image centre, fair to both readings, which stretch the edges differently), its 90th
percentile: the edges, where a wrong model shows, are few.

- With IMU rotations the epipolar geometry is that of a translation alone with the IMU's
  rotation: a wrong model cannot hide in a wrong rotation, so the given reading's error
  against the other's decides. The rotation of an essential matrix on the given reading
  against the IMU's is a figure too.
- Without IMU an essential matrix (5 degrees of freedom) absorbs much of a wrong model over
  two views; the refinement's bundle adjustment, over a window's many views, cannot
  (``refine.adjust_window``'s ``residuals``). Its error and the essential matrices' (the
  other reading fitting better) decide together.

Nothing here changes the poses: the sampler copies tracked points, and the figures are computed
after the VO is done. Thresholds: ``IMU_RATIO`` and the rest below.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from playful.ingest.vo.solvers import translation_known_rotation

__all__ = ["LensFit", "LensSampler", "lens_fit", "lens_warning", "other_model"]

PAIR_PX = 20.0       # median shift of a pair's shared points, px at a focal length of 160 px
MIN_POINTS = 30      # shared points of a pair
MAX_GAP = 40         # tracked frames a pair may span
EVERY = 10           # tracked frames between the starts of two pairs (doubles as the cap thins them)
MAX_PAIRS = 16       # pairs kept; fewer than MIN_PAIRS give no verdict
MIN_PAIRS = 3
RANSAC_PX = 1.0      # inlier threshold of the essential matrices, px at the centre
MAX_POINTS = 100     # of a pair, evenly taken
E_ITERS = 200        # USAC draws of an essential matrix at most (USAC: a tenth of RANSAC's time)
# the verdict, set from 10 synthetic 8 s recordings (4 rooms; 5 pinhole 90 deg, 5 fisheye 150 deg) read
# with their right model and with the other one (same focal length), 90th percentiles in px:
# - with IMU, right: epipolar 0.39-1.72 px, 0.08-0.58 of the other reading's; wrong: 2.02-5.34 px,
#   1.99-7.62 times (all 10 found). Vision rotations against the IMU's: right 0.11-0.37 deg, wrong
#   2.7-7.7 deg (a figure only: a real camera's axes and clock sit less exactly on its IMU's)
IMU_RATIO = 1.5      # with IMU: the given reading's error over the other's above this ...
IMU_PX = 1.0         # ... and above this many px: the lens is wrong
# - without IMU the essential matrix absorbs much of a wrong model over two views; the bundle adjustment
#   over a window's views cannot: right 0.48-1.80 px, wrong 1.51-6.97 px; the epipolar ratio: right
#   0.38-1.08, wrong 1.43-2.38 for a pinhole video read as a fisheye (all 6 found), 0.65-2.51 for a
#   fisheye read as a pinhole (1 of 5 found: a 150 deg fisheye read as a pinhole can fit about as well)
# The GoPro fixtures (approximate Wide lens) give 1-2 pairs, too few for a verdict, and figures in the
# right ranges (epipolar 1.4-2.1 px, ratio 0.50-1.04, bundle 1.19-2.11 px)
BUNDLE_PX = 2.5      # without IMU: the refinement's error above this ...
NO_IMU_RATIO = 1.0   # ... and the other reading fitting the pairs better: the lens is wrong
WRONG_QUALITY = 0.5  # a wrong lens's recording: its frames' pose_quality times this


@dataclass(frozen=True)
class LensFit:
    """How well the recording's tracked points fit the camera model."""

    pairs: int             # frame pairs measured
    epipolar_px: float     # epipolar error (90th percentile, median over pairs) of the given reading, px
    other_px: float        # the same for the other model's reading
    other_model: str       # "pinhole" | "fisheye"
    imu_rotation_deg: float | None = None  # median disagreement of vision and IMU pair rotations (IMU only)
    bundle_px: float | None = None  # median over the refinement's windows of their 90th percentile error
    imu: bool = False      # the pairs' rotations came from the IMU (the epipolar errors are translation-only)

    @property
    def ratio(self) -> float:
        return self.epipolar_px / max(self.other_px, 1e-9)

    @property
    def wrong(self) -> bool:
        if self.pairs < MIN_PAIRS:
            return False
        if self.imu:
            return self.ratio > IMU_RATIO and self.epipolar_px > IMU_PX
        return self.bundle_px is not None and self.bundle_px > BUNDLE_PX and self.ratio > NO_IMU_RATIO

    @property
    def quality_factor(self) -> float:
        """What the frames' ``pose_quality`` is multiplied by."""
        return WRONG_QUALITY if self.wrong else 1.0

    def describe(self, model: str) -> str:
        text = (f"epipolar error {self.epipolar_px:.2f} px read as {model}, {self.other_px:.2f} px read as "
                f"{self.other_model} ({self.pairs} frame pairs)")
        if self.bundle_px is not None:
            text += f", bundle adjustment error {self.bundle_px:.2f} px"
        if self.imu_rotation_deg is not None:
            text += f", vision rotations {self.imu_rotation_deg:.1f} deg from the IMU's"
        return text


def lens_warning(fit: LensFit | None, camera, name: str) -> str | None:
    """The summary's warning for a recording whose lens figures say the camera model is wrong, else None."""
    if fit is None or not fit.wrong:
        return None
    return (f"{name}: the {camera.model} camera model ({camera.source}) does not fit this video: "
            f"{fit.describe(camera.model)}; its poses are doubtful (pose_quality lowered). "
            f"Give the right lens with --calib (the video's lens mode, e.g. Linear or Wide, and camera)")


class LensSampler:
    """Pairs of tracked frames' pixel points, chosen as they are tracked (:meth:`offer`, cheap)."""

    def __init__(self, focal: float):
        self.min_px = PAIR_PX * focal / 160.0
        self.pairs: list[tuple] = []  # (pts1 (n, 2), pts2 (n, 2), R1, R2) pixel points of shared tracks
        self.every = EVERY
        self._first: tuple | None = None  # (index, ids, pts, R_imu)
        self._index = 0
        self._next = 0

    def offer(self, ids: np.ndarray, pts: np.ndarray, R_imu: np.ndarray | None) -> None:
        i, self._index = self._index, self._index + 1
        if self._first is None:
            if i >= self._next and len(ids) >= MIN_POINTS:
                self._first = (i, ids.copy(), np.array(pts, np.float64), R_imu)
            return
        i0, ids0, pts0, R0 = self._first
        _, a, b = np.intersect1d(ids0, ids, assume_unique=True, return_indices=True)
        if len(a) < MIN_POINTS or i - i0 > MAX_GAP or (R0 is None) != (R_imu is None):
            self._first = None
            return
        p1, p2 = pts0[a], np.asarray(pts, np.float64)[b]
        if np.median(np.linalg.norm(p2 - p1, axis=1)) < self.min_px:
            return
        self.pairs.append((p1, p2, R0, R_imu))
        self._first, self._next = None, i + self.every
        if len(self.pairs) > MAX_PAIRS:  # thin out: the pairs stay spread over the whole recording
            self.pairs, self.every = self.pairs[::2], self.every * 2


def other_model(camera):
    """The same focal length and centre read through the other model, without distortion."""
    if camera.model == "fisheye":
        return replace(camera, dist=np.zeros(0), model="pinhole")
    return replace(camera, dist=np.zeros(4), model="fisheye")


def lens_fit(camera, pairs: list[tuple], bundle: list[tuple[float, int]] | None = None) -> LensFit | None:
    """The lens figures of ``pairs`` (:attr:`LensSampler.pairs`) and the refinement's windows' ``bundle``
    errors (``refine.adjust_window``), or None without any pair."""
    if not pairs:
        return None
    imu = any(R1 is not None for _, _, R1, _ in pairs)
    pairs = [p for p in pairs if (p[2] is not None) == imu]  # with IMU, only the pairs it gave rotations
    other = other_model(camera)
    f = camera.focal
    given, alt, rot = [], [], []
    for p1, p2, R1, R2 in pairs:
        step = max(1, len(p1) // MAX_POINTS)  # a few points tell the fit: the cost stays small
        p1, p2 = p1[::step], p2[::step]
        R21 = None if R1 is None else R2.T @ R1  # camera 1 to camera 2, from the IMU's camera-to-world
        e, R = _epipolar_error(camera, p1, p2, f, R21, rotation=True)
        e_other, _ = _epipolar_error(other, p1, p2, f, R21)
        if e is None or e_other is None:
            continue
        given.append(e)
        alt.append(e_other)
        if R21 is not None and R is not None:
            rot.append(np.degrees(np.linalg.norm(cv2.Rodrigues(R @ R21.T)[0])))
    if not given:
        return None
    return LensFit(len(given), float(np.median(given)), float(np.median(alt)), other.model,
                   float(np.median(rot)) if rot else None,
                   float(np.median([p for p, _ in bundle])) if bundle else None, imu)


def _epipolar_error(camera, p1: np.ndarray, p2: np.ndarray, f: float, R21=None, rotation: bool = False):
    """(epipolar error in px at the centre, vision's rotation camera 1 -> 2 or None) of one reading of a
    pair; with ``R21`` (the IMU's) the error is that of a translation alone with that rotation, and
    ``rotation`` asks for vision's rotation all the same (an essential matrix)."""
    x1, x2 = camera.normalise(p1), camera.normalise(p2)
    ok = np.isfinite(x1).all(axis=1) & np.isfinite(x2).all(axis=1)
    ok &= (np.hypot(*x1.T) < 20) & (np.hypot(*x2.T) < 20)  # rays beyond 87 deg: not from this lens
    x1, x2 = x1[ok], x2[ok]
    if len(x1) < MIN_POINTS:
        return None, None
    R = E = None
    if R21 is None or rotation:
        E, mask = cv2.findEssentialMat(x1, x2, np.eye(3), cv2.USAC_ACCURATE, 0.99, RANSAC_PX / f, E_ITERS)
        if E is None or E.shape != (3, 3):
            return None, None
        _, R, _, _ = cv2.recoverPose(E, x1, x2, np.eye(3), mask=mask)
    if R21 is not None:
        t, _ = translation_known_rotation(x1, x2, R21, RANSAC_PX / f)
        if t is None:
            return None, None
        E = _skew(t) @ R21
    b1, b2 = _bearings(x1), _bearings(x2)
    n2 = b1 @ E.T   # epipolar plane normals in camera 2: E b1
    n1 = b2 @ E     # ... and in camera 1: E^T b2
    err = 0.5 * (np.abs(np.sum(n2 * b2, axis=1)) / np.maximum(np.linalg.norm(n2, axis=1), 1e-12)
                 + np.abs(np.sum(n1 * b1, axis=1)) / np.maximum(np.linalg.norm(n1, axis=1), 1e-12))
    err = np.arcsin(np.clip(err, 0, 1)) * f
    return float(np.percentile(err, 90)), R  # the edges, where a wrong model shows, are few


def _skew(t):
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def _bearings(xn: np.ndarray) -> np.ndarray:
    b = np.concatenate([xn, np.ones((len(xn), 1))], axis=1)
    return b / np.linalg.norm(b, axis=1, keepdims=True)
