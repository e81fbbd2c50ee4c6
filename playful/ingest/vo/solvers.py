"""Geometry of the VO: bearings, triangulation, and the RANSAC solvers (known rotation or full PnP).

Conventions: normalised image coordinates ``xn`` (undistorted, ``z = 1``), camera
frame OpenCV (x right, y down, z forward), poses camera-to-world ``(R_wc, C)``.
Thresholds ``thr`` are in normalised units (pixels / focal length).
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from playful.ingest.vo import compiled as _compiled
from playful.ingest.vo.options import VOTuning

__all__ = ["bearing", "triangulate", "project", "translation_known_rotation", "centre_known_rotation", "pnp"]


def bearing(xn: np.ndarray) -> np.ndarray:
    return np.concatenate([xn, np.ones((len(xn), 1))], axis=1)


def triangulate(C1, d1, C2, d2):
    """Midpoints of rays C1 + s d1 and C2 + u d2 (world): (n, 3) points, (n,) s, (n,) u, (n,) angle deg."""
    d1 = d1 / np.linalg.norm(d1, axis=1, keepdims=True)
    d2 = d2 / np.linalg.norm(d2, axis=1, keepdims=True)
    w0 = C1 - C2
    b = np.sum(d1 * d2, axis=1)
    d = np.sum(d1 * w0, axis=1)
    e = np.sum(d2 * w0, axis=1)
    den = np.maximum(1.0 - b * b, 1e-12)
    s = (b * e - d) / den
    u = (e - b * d) / den
    X = 0.5 * ((C1 + s[:, None] * d1) + (C2 + u[:, None] * d2))
    angle = np.degrees(np.arccos(np.clip(b, -1.0, 1.0)))
    return X, s, u, angle


def project(R_wc, C, X):
    """Normalised projections (n, 2) and depths (n,) of world points X in camera (R_wc, C)."""
    Y = (X - C) @ R_wc  # = R_cw (X - C) for each row
    z = Y[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return Y[:, :2] / z[:, None], z


def _draws(n: int, seed: int) -> np.random.Generator:
    """RANSAC's generator for ``n`` points: seeded by the count alone, so that a frame's estimate
    does not depend on the frames before it; another ``seed`` gives other draws."""
    return np.random.default_rng(n if seed == 0 else [seed, n])


@functools.lru_cache(maxsize=4096)
def _pairs(n: int, seed: int, count: int) -> np.ndarray:
    """``count`` index pairs of ``n`` points: the first draws of ``_draws(n, seed)`` (read-only).
    Kept, since a generator costs more to make than the hypotheses it draws, and the same counts
    come back frame after frame."""
    pairs = _draws(n, seed).integers(0, n, size=(count, 2))
    pairs.flags.writeable = False
    return pairs


def draw_order(n: int, seed: int) -> np.ndarray | None:
    """The order to hand ``n`` points to OpenCV's RANSAC and USAC, whose draws no seed reaches (they
    sample by index from a fixed state): None (as given) at seed 0, else a permutation, so that
    another seed makes them draw other samples too."""
    return None if seed == 0 else _order(n, seed)


@functools.lru_cache(maxsize=4096)
def _order(n: int, seed: int) -> np.ndarray:
    order = _draws(n, seed).permutation(n)
    order.flags.writeable = False
    return order


def ordered(order: np.ndarray | None, *arrays) -> tuple:
    """The per-point ``arrays`` in ``order`` (``draw_order``), as given where it is None."""
    return arrays if order is None else tuple(a[order] for a in arrays)


def in_order(mask, order: np.ndarray | None):
    """A per-point mask OpenCV returned for points given in ``order``, back in the caller's order."""
    return mask if order is None or mask is None else mask[np.argsort(order)]


def translation_known_rotation(x1, x2, R21, thr: float, seed: int = 0,
                               iterations: int = VOTuning.ransac_iterations):
    """Unit t21 with t . ((R21 x1) x x2) = 0 by 2-point RANSAC (``iterations`` hypotheses) + least
    squares; sign by cheirality."""
    a = np.cross(bearing(x1) @ R21.T, bearing(x2))
    n = len(a)
    if n < 2:
        return None, np.zeros(n, bool)
    pairs = _pairs(n, seed, iterations * 2)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    ts = np.cross(a[pairs[:, 0]], a[pairs[:, 1]])
    nt = np.linalg.norm(ts, axis=1)
    ts = ts[nt > 1e-12] / nt[nt > 1e-12, None]
    best, best_inl = None, np.zeros(n, bool)
    if len(ts):
        inl_all = np.abs(ts @ a.T) < thr
        h = int(np.argmax(inl_all.sum(axis=1)))
        best, best_inl = ts[h], inl_all[h]
    if best is None or best_inl.sum() < 3:
        return None, best_inl
    for _ in range(2):
        _, _, vt = np.linalg.svd(a[best_inl])
        best = vt[-1]
        best_inl = np.abs(a @ best) < thr
        if best_inl.sum() < 3:
            return None, best_inl
    # cheirality: points in front of both cameras with C1 = 0, C2 = -R21^T t
    d1 = bearing(x1[best_inl])
    d2 = bearing(x2[best_inl]) @ R21  # = R21^T x2 (rows)
    _, s, u, _ = triangulate(np.zeros(3), d1, -R21.T @ best, d2)
    if np.sum((s > 0) & (u > 0)) < np.sum((s < 0) & (u < 0)):
        best = -best
    return best, best_inl


def centre_known_rotation(R_wc, X, x, thr: float, seed: int = 0, compiled: bool = False,
                          iterations: int = VOTuning.ransac_iterations):
    """Camera centre from landmarks with a known rotation: c x (Y - c) = 0, 2-point RANSAC
    (``iterations`` hypotheses).

    Each point gives two linear equations in c; their 3x3 normal equations are formed
    once per point, so every hypothesis and every reweighted solve is a sum of them.
    ``compiled``: in numba's kernel (``kernels``; the same, to rounding), else in numpy.
    """
    Y = X @ R_wc  # R_cw X
    n = len(Y)
    pairs = np.sort(_pairs(n, seed, iterations), axis=1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    if not len(pairs):
        return None, np.zeros(n, bool)
    if compiled:
        inl, c = np.empty(n, bool), np.empty(3)
        ok = _compiled.kernels(required=True).centre_known_rotation(
            np.ascontiguousarray(Y), np.ascontiguousarray(x, np.float64), np.ascontiguousarray(pairs), float(thr),
            inl, c)
        return (R_wc @ c if ok else None), inl
    N, g = _centre_equations(Y, x)
    best_inl = _best_pair_inliers(N, g, Y, x, pairs, thr)
    if best_inl.sum() < 3:
        return None, best_inl
    c = _solve_centre(N, g, best_inl)
    for _ in range(3):  # reweight by 1/depth: algebraic -> reprojection error
        r, z = _centre_residual(Y, x, c)
        inl = r < thr
        if inl.sum() < 3:
            return None, inl
        c = _solve_centre(N, g, inl, 1.0 / np.maximum(z[inl], 1e-6) ** 2)
    inl = _centre_residual(Y, x, c)[0] < thr
    return R_wc @ c, inl


_EPS3 = 1e-12 * np.eye(3)


def _centre_equations(Y: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each point's (3, 3) normal matrix and (3,) right-hand side of c x (Y - c) = 0."""
    n = len(Y)
    u, v = x[:, 0], x[:, 1]
    # rows [1, 0, -u] and [0, 1, -v]; right-hand sides Y0 - u Y2 and Y1 - v Y2
    b0, b1 = Y[:, 0] - u * Y[:, 2], Y[:, 1] - v * Y[:, 2]
    N = np.zeros((n, 3, 3))
    N[:, 0, 0] = N[:, 1, 1] = 1.0
    N[:, 0, 2] = N[:, 2, 0] = -u
    N[:, 1, 2] = N[:, 2, 1] = -v
    N[:, 2, 2] = u * u + v * v
    return N, np.stack([b0, b1, -u * b0 - v * b1], axis=1)


def _best_pair_inliers(N, g, Y, x, pairs, thr: float) -> np.ndarray:
    """The inliers of the best two-point hypothesis, all hypotheses solved at once."""
    cs = np.linalg.solve(N[pairs[:, 0]] + N[pairs[:, 1]] + _EPS3,
                         (g[pairs[:, 0]] + g[pairs[:, 1]])[..., None])[..., 0]
    Z = Y[None, :, :] - cs[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        d = Z[..., :2] / Z[..., 2:3] - x[None]
    inl_all = (d[..., 0] ** 2 + d[..., 1] ** 2 < thr * thr) & (Z[..., 2] > 0)
    return inl_all[int(np.argmax(inl_all.sum(axis=1)))]


def _solve_centre(N, g, sel, w2=None) -> np.ndarray:
    if w2 is None:
        return np.linalg.solve(N[sel].sum(0) + _EPS3, g[sel].sum(0))
    return np.linalg.solve(np.einsum("n,nij->ij", w2, N[sel]) + _EPS3, w2 @ g[sel])


def _centre_residual(Y, x, c) -> tuple[np.ndarray, np.ndarray]:
    """Reprojection error of each point from centre ``c`` (inf behind the camera), and its depth."""
    Z = Y - c
    with np.errstate(divide="ignore", invalid="ignore"):
        d = Z[:, :2] / Z[:, 2:3] - x
    r = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
    return np.where(Z[:, 2] > 0, r, np.inf), Z[:, 2]


def pnp(X, x, prev, thr: float, seed: int = 0):
    """(R_wc, C, inlier mask) by cv2.solvePnPRansac (from ``prev``'s pose if valid) + LM refinement;
    ``seed``: the order RANSAC sees the points in (``draw_order``)."""
    guess = prev is not None and prev.valid
    rvec = tvec = None
    if guess:
        R_cw = prev.R.T
        rvec, _ = cv2.Rodrigues(R_cw)
        tvec = (-R_cw @ prev.C).reshape(3, 1)
    order = draw_order(len(X), seed)
    Xo, xo = ordered(order, X, x)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(Xo.reshape(-1, 1, 3), xo.reshape(-1, 1, 2), np.eye(3), None,
                                             rvec, tvec, useExtrinsicGuess=guess, iterationsCount=100,
                                             reprojectionError=thr, confidence=0.999,
                                             flags=cv2.SOLVEPNP_ITERATIVE)
    mask = np.zeros(len(X), bool)
    if not ok or inl is None or len(inl) < 4:
        return None, None, mask
    mask[inl.ravel() if order is None else order[inl.ravel()]] = True
    rvec, tvec = cv2.solvePnPRefineLM(X[mask].reshape(-1, 1, 3), x[mask].reshape(-1, 1, 2), np.eye(3), None,
                                      rvec, tvec)
    R_cw, _ = cv2.Rodrigues(rvec)
    R_wc = R_cw.T
    C = -R_wc @ tvec.ravel()
    p, z = project(R_wc, C, X)
    mask = (np.linalg.norm(p - x, axis=1) < thr) & (z > 0)
    return R_wc, C, mask
