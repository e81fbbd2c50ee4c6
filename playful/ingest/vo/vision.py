"""What the images alone say about a frame's motion: two-view solutions and rotations without the IMU.

:class:`~playful.ingest.vo.visual_only.VisualOnlyOdometry` takes every rotation from
here; :class:`~playful.ingest.vo.imu_aided.ImuAidedOdometry` only where the IMU has
a gap. Conventions as in ``solvers``: normalised points, camera-to-world poses.

- Starting a map (:func:`vision_two_view`): a frame whose motion the nearest rotation
  to a homography explains (to ``still_px``) is a zero step; one it explains less well
  but within the parallax a map needs waits (the essential matrix would be
  near-degenerate, and a map built on its noise would misdirect the actions that
  follow); otherwise the essential matrix gives the rotation and the baseline.
- Posing a frame on a map (:func:`vision_pose`): PnP, whose rotation couples with the
  landmarks' depth errors, replaced by the rotation of an essential matrix to the last
  keyframe from all common tracks where the two agree (:func:`refined_rotation`).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import cv2
import numpy as np

from playful.ingest.vo.frames import Frame, common
from playful.ingest.vo.options import Thresholds, VOTuning
from playful.ingest.vo.solvers import bearing, centre_known_rotation, draw_order, in_order, ordered, pnp

__all__ = ["TwoView", "Verdict", "essential", "nearest_rotation", "normalised_normals",
           "parallax_px", "refined_rotation", "vision_pose", "vision_two_view"]


class Verdict(Enum):
    """What a frame's two-view solution to the first view of a map says."""

    TURNED = "turned"      # a rotation explains its motion: a zero step
    WAIT = "wait"          # too little parallax, or no solution, yet
    BASELINE = "baseline"  # a rotation and a translation direction to start the map on


@dataclass(frozen=True)
class TwoView:
    verdict: Verdict
    R21: np.ndarray | None = None      # first view to this frame (X2 = R21 X1 + t21): TURNED, BASELINE
    t21: np.ndarray | None = None      # unit translation direction: BASELINE
    inliers: np.ndarray | None = None  # (n,) bool over the common tracks: BASELINE


def parallax_px(x1: np.ndarray, x2: np.ndarray, R21: np.ndarray, f: float) -> float:
    """Median |x2 - proj(R21 x1)| in pixels: image motion not explained by rotation."""
    y = bearing(x1) @ R21.T
    with np.errstate(divide="ignore", invalid="ignore"):
        p = y[:, :2] / y[:, 2:3]
    d = np.linalg.norm(p - x2, axis=1)
    d = d[np.isfinite(d)]
    return float(np.median(d)) * f if len(d) else 0.0


def essential(x1: np.ndarray, x2: np.ndarray, method: int, threshold: float, seed: int):
    """cv2.findEssentialMat on normalised points, given in the seed's order (``draw_order``);
    its inlier mask comes back in the caller's order."""
    order = draw_order(len(x1), seed)
    E, m = cv2.findEssentialMat(*ordered(order, x1, x2), np.eye(3), method=method, prob=0.999, threshold=threshold)
    return E, in_order(m, order)


def nearest_rotation(H: np.ndarray) -> np.ndarray:
    """The rotation nearest a homography (whose scale has either sign)."""
    H = H if np.linalg.det(H) > 0 else -H
    U, _, Vt = np.linalg.svd(H)
    return U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt


def normalised_normals(camera, pts: np.ndarray, xn: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Edge normals (pixels) as normalised coordinates see them: across the image of the edge's
    tangent, a pixel along it undistorted (a fisheye lens turns directions)."""
    out = np.zeros_like(xn)
    on = np.flatnonzero(np.any(normals != 0, axis=1))
    if len(on):
        tangent = camera.normalise(pts[on] + np.stack([-normals[on, 1], normals[on, 0]], 1)) - xn[on]
        tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
        out[on] = np.stack([tangent[:, 1], -tangent[:, 0]], 1)
    return out


def vision_two_view(fr: Frame, x1: np.ndarray, x2: np.ndarray, need: float, th: Thresholds, tuning: VOTuning,
                    seed: int) -> TwoView:
    """``fr`` against the first view of a map (common tracks ``x1`` there, ``x2`` in ``fr``) when only
    the images tell the rotation; ``need``: the parallax (px) a map starts on. A frame whose motion a
    rotation explains to within ``need`` keeps that rotation as ``fr.R_rel``."""
    raw = float(np.median(np.linalg.norm(x2 - x1, axis=1))) * th.f
    if raw < th.pause_px:  # no image motion at all
        return TwoView(Verdict.TURNED, np.eye(3))
    turned = _homography_rotation(fr, x1, x2, need, th, tuning, seed)
    if turned is not None:
        return turned
    if raw < need or fr.R_rel is not None:
        return TwoView(Verdict.WAIT)
    E, m = essential(x1, x2, cv2.RANSAC, th.ransac, seed)
    if E is None or E.shape != (3, 3):
        return TwoView(Verdict.WAIT)
    _, R21, t21, m2 = cv2.recoverPose(E, x1, x2, np.eye(3), mask=m.copy())
    inl = m2.ravel() > 0
    if not inl.sum() or parallax_px(x1[inl], x2[inl], R21, th.f) < need:
        return TwoView(Verdict.WAIT)
    return TwoView(Verdict.BASELINE, R21, t21.ravel(), inl)


def _homography_rotation(fr: Frame, x1: np.ndarray, x2: np.ndarray, need: float, th: Thresholds,
                         tuning: VOTuning, seed: int) -> TwoView | None:
    """TURNED where the nearest rotation to a homography explains the motion to ``still_px``; else
    None, with ``fr.R_rel`` that rotation where it explains the motion to within ``need``."""
    order = draw_order(len(x1), seed)  # only the inlier count is read: the mask need not go back in order
    H, hm = cv2.findHomography(*ordered(order, x1, x2), cv2.RANSAC, th.ransac, maxIters=tuning.homography_iterations)
    if H is None or hm is None or hm.sum() < tuning.min_inliers:
        return None
    Rh = nearest_rotation(H)
    par = parallax_px(x1, x2, Rh, th.f)
    if par < th.still_px:
        return TwoView(Verdict.TURNED, Rh)
    fr.R_rel = Rh if par < need else None
    return None


def vision_pose(fr: Frame, keyframe: Frame | None, X: np.ndarray, x: np.ndarray, prev: Frame | None,
                th: Thresholds, tuning: VOTuning, seed: int, compiled: bool):
    """(R_wc, C, inlier mask) of ``fr`` from landmarks ``X`` seen at ``x``: PnP (from ``prev``'s pose),
    its rotation refined against ``keyframe`` (:func:`refined_rotation`); C is None where PnP fails."""
    R, C, inl = pnp(X, x, prev, th.ransac, seed)
    if C is not None:
        R, C, inl = refined_rotation(keyframe, fr, R, C, inl, X, x, th, tuning, seed, compiled)
    return R, C, inl


def refined_rotation(ref: Frame | None, fr: Frame, R: np.ndarray, C: np.ndarray, inl: np.ndarray, X: np.ndarray,
                     x: np.ndarray, th: Thresholds, tuning: VOTuning, seed: int, compiled: bool):
    """PnP's pose (R, C, inl) of ``fr``, or one with the rotation of the essential matrix to ``ref`` from
    all common tracks (``cv2.USAC_ACCURATE``: RANSAC with local optimisation), about 5x closer than
    PnP's, whose rotations couple with the landmarks' depth errors. Taken where it agrees with PnP
    within ``e_agree_deg`` (which rejects the wrong decompositions of a near-zero baseline), its
    centre then solved for that rotation (``compiled``: in numba's kernel)."""
    if ref is None or ref is fr or ref.R is None:
        return R, C, inl
    ia, ib = common(ref, fr)
    if len(ia) < tuning.e_min_points:
        return R, C, inl
    E, _ = essential(ref.xn[ia], fr.xn[ib], cv2.USAC_ACCURATE, th.ransac, seed)
    if E is None or E.shape != (3, 3):
        return R, C, inl
    # E gives two rotations, the second turned 180 deg about the baseline: only the one nearer
    # PnP's can agree with it (choosing by cheirality, cv2.recoverPose, costs as much as the rest)
    candidates = [ref.R @ R21.T for R21 in cv2.decomposeEssentialMat(E)[:2]]
    off = [np.degrees(np.arccos(np.clip((np.trace(Rc.T @ R) - 1) / 2, -1, 1))) for Rc in candidates]
    if min(off) > tuning.e_agree_deg:
        return R, C, inl
    R_e = candidates[int(np.argmin(off))]
    C_e, inl_e = centre_known_rotation(R_e, X, x, th.ransac, seed, compiled, tuning.ransac_iterations)
    if C_e is None or inl_e.sum() < 0.8 * inl.sum():
        return R, C, inl
    return R_e, C_e, inl_e
