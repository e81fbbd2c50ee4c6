"""The VO's inner loops, compiled by numba (``compiled.kernels`` loads them): the bundle
adjustment's per-observation work (:func:`bundle.bundle_adjust`: residuals and cost, the normal
equations' blocks, the points' damped inverses and the coupling times them) and the
known-rotation centre's RANSAC (:func:`solvers.centre_known_rotation`).

Their numpy versions spend their time in per-call overhead, not arithmetic: a bundle
adjustment's blocks are 2 x 6, a tracking window has about 1300 observations, and each
iteration makes some forty numpy calls; without IMU the bundle adjustments are on the
ingest's critical path. Here one loop over the observations forms every block (what is left
is numpy's Schur product and solve), and the kernels release the GIL, so the refinement's
thread and tracking adjust at the same time. The same sums,
added in another order: the results agree with the numpy versions to rounding
(``tests/ingest/vo/test_bundle.py``, ``test_solvers.py``). Compiled on first use and cached
(numba's ``cache=True``: beside this file, or in the user's cache directory where that is
read-only); a few seconds, once.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["centre_known_rotation", "check", "cost", "coupling_times_inverse", "damped_inverse", "linearise"]

# cached across processes; the GIL released while they run; a division by zero gives inf or nan as
# in numpy (the callers' finiteness checks then reject the step or hypothesis) rather than raising
# ZeroDivisionError, which no caller expects
_JIT = dict(cache=True, nogil=True, error_model="numpy")


@njit(**_JIT)
def _residual(R, C, X, c, p, obs, normal, along, f, out):
    """Observation (camera c, point p)'s whitened pixel residual into ``out``; returns the camera-frame
    point, its clamped depth and the whitening's entries."""
    d0, d1, d2 = X[p, 0] - C[c, 0], X[p, 1] - C[c, 1], X[p, 2] - C[c, 2]
    y0 = R[c, 0, 0] * d0 + R[c, 1, 0] * d1 + R[c, 2, 0] * d2  # R_cw (X - C)
    y1 = R[c, 0, 1] * d0 + R[c, 1, 1] * d1 + R[c, 2, 1] * d2
    y2 = R[c, 0, 2] * d0 + R[c, 1, 2] * d1 + R[c, 2, 2] * d2
    z = max(y2, 1e-6)  # behind the camera: a large, finite residual
    r0, r1 = (y0 / z - obs[0]) * f, (y1 / z - obs[1]) * f
    n0, n1 = normal[0], normal[1]
    if n0 != 0.0 or n1 != 0.0:  # on an edge: along I + (1 - along) n n^T
        l00, l01, l11 = along + (1 - along) * n0 * n0, (1 - along) * n0 * n1, along + (1 - along) * n1 * n1
    else:
        l00, l01, l11 = 1.0, 0.0, 1.0
    out[0], out[1] = l00 * r0 + l01 * r1, l01 * r0 + l11 * r1
    return y0, y1, y2, z, l00, l01, l11


@njit(**_JIT)
def cost(R, C, X, cam, pt, obs, normals, along, f, huber, err):
    """The Huber cost at (R, C, X); each observation's pixel error into ``err``."""
    r = np.empty(2)
    total = 0.0
    for k in range(len(cam)):
        _residual(R, C, X, cam[k], pt[k], obs[k], normals[k], along, f, r)
        e = np.sqrt(r[0] * r[0] + r[1] * r[1])
        err[k] = e
        total += 0.5 * e * e if e <= huber else huber * (e - 0.5 * huber)
    return total


@njit(**_JIT)
def linearise(R, C, X, cam, pt, obs, normals, along, f, huber, slot, col, U, gp, V, gl, Wd):
    """The reweighted normal equations at (R, C, X), into U (nf, 6, 6) and gp (nf, 6) of the free
    poses (``slot`` of each observation's camera, -1: held), V (m, 3, 3) and gl (m, 3) of the points,
    and the dense pose-point coupling Wd (6 nf, 3 m), point p in columns 3 col[p]..."""
    U[:] = 0.0
    gp[:] = 0.0
    V[:] = 0.0
    gl[:] = 0.0
    Wd[:] = 0.0
    r = np.empty(2)
    G = np.empty((2, 6))  # [Jw | Jx]: of the pose's rotation vector, and of the point (minus the centre)
    for k in range(len(cam)):
        c, p = cam[k], pt[k]
        y0, y1, y2, z, l00, l01, l11 = _residual(R, C, X, c, p, obs[k], normals[k], along, f, r)
        e = np.sqrt(r[0] * r[0] + r[1] * r[1])
        w = 1.0 if e <= huber else huber / max(e, 1e-12)
        a, b0, b1 = f / z, -f * y0 / (z * z), -f * y1 / (z * z)
        j00, j01, j02 = -b0 * y1, a * -y2 + b0 * y0, a * y1  # d/dw of R_wc exp([w]): [Y]x
        j10, j11, j12 = a * y2 - b1 * y1, b1 * y0, -a * y0
        G[0, 0], G[0, 1], G[0, 2] = l00 * j00 + l01 * j10, l00 * j01 + l01 * j11, l00 * j02 + l01 * j12
        G[1, 0], G[1, 1], G[1, 2] = l01 * j00 + l11 * j10, l01 * j01 + l11 * j11, l01 * j02 + l11 * j12
        for i in range(3):  # d/dX = P R_cw
            x0, x1 = a * R[c, i, 0] + b0 * R[c, i, 2], a * R[c, i, 1] + b1 * R[c, i, 2]
            G[0, 3 + i], G[1, 3 + i] = l00 * x0 + l01 * x1, l01 * x0 + l11 * x1
        for i in range(3):
            gl[p, i] += w * (G[0, 3 + i] * r[0] + G[1, 3 + i] * r[1])
            for j in range(3):
                V[p, i, j] += w * (G[0, 3 + i] * G[0, 3 + j] + G[1, 3 + i] * G[1, 3 + j])
        s = slot[k]
        if s < 0:
            continue
        q = 3 * col[p]
        for i in range(6):
            gp[s, i] += w * (G[0, i] * r[0] + G[1, i] * r[1])
            for j in range(6):
                U[s, i, j] += w * (G[0, i] * G[0, j] + G[1, i] * G[1, j])
            for j in range(3):
                Wd[6 * s + i, q + j] = w * (G[0, i] * G[0, 3 + j] + G[1, i] * G[1, 3 + j])
    return 0


@njit(**_JIT)
def damped_inverse(V, lam, Vi):
    """Vi = (V + lam max(diag V, 1e-9) + 1e-9 I)^-1 for each point's 3 x 3 block (by cofactors)."""
    for p in range(V.shape[0]):
        a = V[p, 0, 0] + lam * max(V[p, 0, 0], 1e-9) + 1e-9
        e = V[p, 1, 1] + lam * max(V[p, 1, 1], 1e-9) + 1e-9
        i = V[p, 2, 2] + lam * max(V[p, 2, 2], 1e-9) + 1e-9
        b, c, d, f, g, h = V[p, 0, 1], V[p, 0, 2], V[p, 1, 0], V[p, 1, 2], V[p, 2, 0], V[p, 2, 1]
        A, B, K = e * i - f * h, f * g - d * i, d * h - e * g
        det = a * A + b * B + c * K
        Vi[p, 0, 0], Vi[p, 1, 0], Vi[p, 2, 0] = A / det, B / det, K / det
        Vi[p, 0, 1], Vi[p, 1, 1], Vi[p, 2, 1] = (c * h - b * i) / det, (a * i - c * g) / det, (b * g - a * h) / det
        Vi[p, 0, 2], Vi[p, 1, 2], Vi[p, 2, 2] = (b * f - c * e) / det, (c * d - a * f) / det, (a * e - b * d) / det
    return 0


@njit(**_JIT)
def coupling_times_inverse(Wd, Vi, slot, pt, col, WVi):
    """WVi = Wd blockdiag(Vi) (both dense, point p in columns 3 col[p]...), block by block where an
    observation of a free pose put one."""
    WVi[:] = 0.0
    for k in range(len(slot)):
        s = slot[k]
        if s < 0:
            continue
        p = pt[k]
        q = 3 * col[p]
        for i in range(6 * s, 6 * s + 6):
            w0, w1, w2 = Wd[i, q], Wd[i, q + 1], Wd[i, q + 2]
            for j in range(3):
                WVi[i, q + j] = w0 * Vi[p, 0, j] + w1 * Vi[p, 1, j] + w2 * Vi[p, 2, j]
    return 0


@njit(**_JIT)
def _centre(Y, x, inl, w, eps, c):
    """c = (sum w_p N_p + eps I)^-1 sum w_p g_p over the points where ``inl``: the normal equations
    of c x (Y_p - c) = 0, rows [1, 0, -u] and [0, 1, -v], by cofactors."""
    a02 = a12 = a22 = b0 = b1 = b2 = s = 0.0
    for p in range(Y.shape[0]):
        if not inl[p]:
            continue
        q = w[p]
        u, v = x[p, 0], x[p, 1]
        r0, r1 = Y[p, 0] - u * Y[p, 2], Y[p, 1] - v * Y[p, 2]
        s += q
        a02 -= q * u
        a12 -= q * v
        a22 += q * (u * u + v * v)
        b0 += q * r0
        b1 += q * r1
        b2 += q * (-u * r0 - v * r1)
    a00 = s + eps
    a11 = s + eps
    a22 += eps
    # symmetric [[a00, 0, a02], [0, a11, a12], [a02, a12, a22]]
    k00, k01, k02 = a11 * a22 - a12 * a12, a02 * a12, -a11 * a02
    k11, k12, k22 = a00 * a22 - a02 * a02, -a00 * a12, a00 * a11
    det = a00 * k00 + a02 * k02
    c[0] = (k00 * b0 + k01 * b1 + k02 * b2) / det
    c[1] = (k01 * b0 + k11 * b1 + k12 * b2) / det
    c[2] = (k02 * b0 + k12 * b1 + k22 * b2) / det


@njit(**_JIT)
def _inliers(Y, x, c, thr, inl, depth):
    """Points whose reprojection from centre c is within ``thr`` (and in front) into ``inl``, their
    depths into ``depth``; returns their count."""
    count = 0
    for p in range(Y.shape[0]):
        z = Y[p, 2] - c[2]
        depth[p] = z
        inl[p] = False
        if z > 0:  # behind the camera: never an inlier
            d0, d1 = (Y[p, 0] - c[0]) / z - x[p, 0], (Y[p, 1] - c[1]) / z - x[p, 1]
            inl[p] = np.sqrt(d0 * d0 + d1 * d1) < thr
        count += inl[p]
    return count


@njit(**_JIT)
def centre_known_rotation(Y, x, pairs, thr, inl, c):
    """:func:`solvers.centre_known_rotation` on camera-frame points ``Y`` (R_cw X) and their
    normalised observations ``x``, hypotheses from the point ``pairs`` (distinct): the centre
    (camera frame) into ``c`` and its inliers into ``inl``; False where fewer than three remain
    (``inl`` then holds the inliers that were too few)."""
    n = Y.shape[0]
    eps = 1e-12
    ones, depth, pick = np.ones(n), np.empty(n), np.zeros(n, np.bool_)
    best, best_count = 0, -1
    for h in range(pairs.shape[0]):  # every hypothesis: the centre two points give
        pick[pairs[h, 0]] = pick[pairs[h, 1]] = True
        _centre(Y, x, pick, ones, eps, c)
        pick[pairs[h, 0]] = pick[pairs[h, 1]] = False
        count = _inliers(Y, x, c, thr, inl, depth)
        if count > best_count:
            best, best_count = h, count
    pick[pairs[best, 0]] = pick[pairs[best, 1]] = True
    _centre(Y, x, pick, ones, eps, c)
    if _inliers(Y, x, c, thr, inl, depth) < 3:
        return False
    _centre(Y, x, inl, ones, eps, c)
    w = np.empty(n)
    for _ in range(3):  # reweight by 1/depth: algebraic -> reprojection error
        if _inliers(Y, x, c, thr, inl, depth) < 3:
            return False
        for p in range(n):
            w[p] = 1.0 / max(depth[p], 1e-6) ** 2
        _centre(Y, x, inl, w, eps, c)
    _inliers(Y, x, c, thr, inl, depth)
    return True


def check() -> None:
    """Compile (or load from the cache) every kernel, on a problem of one observation; raises where
    numba cannot compile or cache here, before an adjustment relies on it."""
    R, C, X = np.eye(3)[None].copy(), np.zeros((1, 3)), np.array([[0.0, 0.0, 2.0]])
    ints, obs, normals = np.zeros(1, np.int64), np.zeros((1, 2)), np.zeros((1, 2))
    U, gp, V, gl, Vi = np.empty((1, 6, 6)), np.empty((1, 6)), np.empty((1, 3, 3)), np.empty((1, 3)), np.empty((1, 3, 3))
    Wd, WVi = np.empty((6, 3)), np.empty((6, 3))
    cost(R, C, X, ints, ints, obs, normals, 0.1, 100.0, 0.5, np.empty(1))
    linearise(R, C, X, ints, ints, obs, normals, 0.1, 100.0, 0.5, ints, ints, U, gp, V, gl, Wd)
    damped_inverse(V, 1e-3, Vi)
    coupling_times_inverse(Wd, Vi, ints, ints, ints, WVi)
    Y = np.array([[0.0, 0.0, 2.0], [0.1, 0.0, 2.0], [0.0, 0.1, 2.0]])
    centre_known_rotation(Y, Y[:, :2] / 2.0, np.array([[0, 1], [1, 2]]), 0.01, np.zeros(3, np.bool_), np.empty(3))
