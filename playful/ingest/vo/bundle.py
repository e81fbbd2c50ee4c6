"""Bundle adjustment: camera poses and landmarks refined together by robust reprojection error.

Used without IMU, where rotations come from vision: a PnP or two-view rotation
error of a tenth of a degree turns a 2 cm step at 1 m into a 5 degree direction
error, and per-frame solvers cannot share evidence across frames. Solving poses
and points jointly over many frames averages those errors out.

Poses are camera-to-world ``(R_wc, C)``, perturbed on the right (``R_wc exp([w])``);
observations are normalised image coordinates; residuals are in pixels (``f``)
with a Huber loss (iteratively reweighted), so a drifting track costs linearly,
not quadratically. Levenberg-Marquardt with analytic Jacobians, re-linearised at
each accepted step; the points are eliminated (Schur complement of their 3x3
blocks), leaving a dense system in the free poses. The pose-point coupling is
held as a dense (6 poses x 3 points) matrix: for the VO's windows (at most
``refine.BA_WINDOW`` poses, a few thousand points, tens of MB) BLAS forms the
Schur complement faster than a ``scipy.sparse`` product (with the block sums
below, the benchmark's seed-1 bundle adjustments take 1.5 s of CPU instead of 4.4).
(``scipy.optimize.least_squares`` with LSMR converged too slowly on these
problems, its sparse direct solve on the full system was slower.) The block sums
by point and by pose are ``np.bincount`` s: no scipy, whose import alone cost a
third of a second of each no-IMU ingest.
"""

from __future__ import annotations

import numpy as np

__all__ = ["bundle_adjust", "rotvec_to_matrix"]


def rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    """(n, 3) rotation vectors to (n, 3, 3) matrices (Rodrigues)."""
    th = np.linalg.norm(w, axis=1)
    k = w / np.maximum(th, 1e-12)[:, None]
    K = np.zeros((len(w), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 0] = -k[:, 2], k[:, 1], k[:, 2]
    K[:, 1, 2], K[:, 2, 0], K[:, 2, 1] = -k[:, 0], -k[:, 1], k[:, 0]
    s, c = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
    return np.eye(3)[None] + s * K + (1 - c) * (K @ K)


def bundle_adjust(R: np.ndarray, C: np.ndarray, X: np.ndarray, cam: np.ndarray, pt: np.ndarray,
                  obs: np.ndarray, free: np.ndarray, f: float, huber_px: float = 1.0,
                  iterations: int = 5, normals: np.ndarray | None = None,
                  along: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Refine (n, 3, 3) rotations R, (n, 3) centres C of the poses where ``free`` and all (m, 3)
    points X from observations ``obs[k]`` (normalised) of point ``pt[k]`` in camera ``cam[k]``.

    ``normals[k]``, where non-zero, is the unit normal of the edge observation k lies on: its
    error along the edge counts by ``along`` only (a KLT point there slides; the residual is
    whitened by ``along I + (1 - along) n n^T``, a point-on-line constraint where ``along`` = 0).

    Poses not free fix the gauge (at least one must be fixed; the scale is left where the
    damped steps keep it). A camera observes a point at most once. At most ``iterations``
    accepted steps. Returns (R, C, X, per-observation pixel error, whitened as the edge normals say).
    """
    n, m, k = len(R), len(X), len(obs)
    if k and np.bincount(np.asarray(cam, np.int64) * m + pt, minlength=n * m).max() > 1:
        raise ValueError("bundle adjustment: a camera observes a point more than once")
    fi = np.flatnonzero(free)
    slot = np.full(n, -1)
    slot[fi] = np.arange(len(fi))
    nf = len(fi)
    cs = slot[cam]  # pose slot of each observation (-1: fixed)
    ho = np.flatnonzero(cs >= 0)

    # the whitening of the edge observations' residuals (the others' is the identity)
    on_edge = np.flatnonzero(np.any(normals != 0, axis=1)) if normals is not None else np.zeros(0, int)
    if len(on_edge):
        ne = normals[on_edge]
        L = along * np.eye(2) + (1 - along) * (ne[:, :, None] * ne[:, None, :])

    def moved(step):
        """The poses and points after ``step`` (free poses' rotation vectors, their centres, the points)."""
        w, c = step[:3 * nf].reshape(nf, 3), step[3 * nf:6 * nf].reshape(nf, 3)
        Rn, Cn = R.copy(), C.copy()
        Rn[fi] = R[fi] @ rotvec_to_matrix(w)
        Cn[fi] = C[fi] + c
        return Rn, Cn, X + step[6 * nf:].reshape(m, 3)

    def residuals(R, C, X):
        """(k, 2) pixel residuals and the camera-frame points they come from (for the Jacobian there)."""
        Rk = R[cam]
        Y = np.einsum("kji,kj->ki", Rk, X[pt] - C[cam])  # R_cw (X - C)
        z = np.maximum(Y[:, 2], 1e-6)  # behind the camera: a large, finite residual
        r = (Y[:, :2] / z[:, None] - obs) * f
        if len(on_edge):
            r[on_edge] = np.einsum("kij,kj->ki", L, r[on_edge])
        return r, (Rk, Y, z)

    def blocks(Rk, Y, z):
        """Per-observation Jacobians: (k, 2, 6) of the pose (w, C), (k, 2, 3) of the point."""
        # d projection / d Y (pixels) is [[a, 0, b0], [0, a, b1]]: written out, not as (k, 2, 3) products
        a, b = (f / z)[:, None], -f * Y[:, :2] / (z ** 2)[:, None]
        J = np.empty((k, 2, 6))
        # d/dw of R_wc exp([w]): dY/dw = [Y]x, whose rows are (0, -Y2, Y1), (Y2, 0, -Y0), (-Y1, Y0, 0)
        J[:, 0, 0], J[:, 0, 1], J[:, 0, 2] = -b[:, 0] * Y[:, 1], a[:, 0] * -Y[:, 2] + b[:, 0] * Y[:, 0], a[:, 0] * Y[:, 1]
        J[:, 1, 0], J[:, 1, 1], J[:, 1, 2] = a[:, 0] * Y[:, 2] - b[:, 1] * Y[:, 1], b[:, 1] * Y[:, 0], -a[:, 0] * Y[:, 0]
        PR = np.empty((k, 2, 3))  # d/dX = P R_cw, so d/dC = -P R_cw
        PR[:, 0] = a * Rk[:, :, 0] + b[:, :1] * Rk[:, :, 2]
        PR[:, 1] = a * Rk[:, :, 1] + b[:, 1:] * Rk[:, :, 2]
        J[:, :, 3:] = -PR
        if len(on_edge):
            J[on_edge], PR[on_edge] = L @ J[on_edge], L @ PR[on_edge]
        return J, PR

    def cost(r):  # Huber, on each observation's pixel error
        e = np.linalg.norm(r, axis=1)
        return float(np.sum(np.where(e <= huber_px, 0.5 * e ** 2, huber_px * (e - 0.5 * huber_px))))

    # Levenberg-Marquardt, iteratively reweighted for Huber; the points are eliminated (Schur
    # complement, 3x3 blocks), leaving a dense system of the free poses' 6 parameters each.
    # Each accepted step moves R, C, X, so the parameters are always zero where the system is formed
    r, at_point = residuals(R, C, X)
    c0 = cost(r)
    lam = 1e-3
    to_point, to_pose = _GroupSums(pt, m), _GroupSums(cs[ho], nf)
    # where each observation's (6, 3) pose-point block lands in the dense (6 nf, 3 m) coupling
    at = ((6 * cs[ho][:, None, None] + np.arange(6)[None, :, None]) * (3 * m)
          + 3 * pt[ho][:, None, None] + np.arange(3)[None, None, :]).ravel()
    bi = (6 * np.arange(nf)[:, None, None] + np.arange(6)[None, :, None]).repeat(6, axis=2)
    for _ in range(iterations):
        A, B = blocks(*at_point)
        A = A[ho]
        e = np.linalg.norm(r, axis=1)
        wt = np.where(e <= huber_px, 1.0, huber_px / np.maximum(e, 1e-12))[:, None, None]
        rk = r.reshape(k, 2, 1)
        Bt = np.transpose(B, (0, 2, 1))
        V = to_point((Bt @ (wt * B)).reshape(k, 9)).reshape(m, 3, 3)
        gl = to_point((Bt @ (wt * rk))[..., 0])
        At = np.transpose(A, (0, 2, 1))
        U = to_pose((At @ (wt[ho] * A)).reshape(len(ho), 36)).reshape(nf, 6, 6)
        gp = to_pose((At @ (wt[ho] * rk[ho]))[..., 0])
        Wk = At @ (wt[ho] * B[ho])  # (h, 6, 3) pose-point coupling of each observation
        Wd = np.zeros((6 * nf, 3 * m))
        Wd.reshape(-1)[at] = Wk.ravel()
        dU = np.einsum("nii->ni", U)
        dV = np.einsum("mii->mi", V)
        improved = False
        for _ in range(6):
            Vi = np.linalg.inv(V + (lam * np.maximum(dV, 1e-9))[:, :, None] * np.eye(3) + 1e-9 * np.eye(3))
            WVi = np.zeros((6 * nf, 3 * m))
            WVi.reshape(-1)[at] = (Wk @ Vi[pt[ho]]).ravel()
            S = -(WVi @ Wd.T)  # (dsyrk on W chol(V^-1) was no faster, nor a Cholesky solve below)
            S[bi, np.transpose(bi, (0, 2, 1))] += U + (lam * np.maximum(dU, 1e-9))[:, :, None] * np.eye(6) \
                + 1e-9 * np.eye(6)
            rhs = -gp.ravel() + WVi @ gl.ravel()
            try:
                dp = np.linalg.solve(S, rhs)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            dl = np.einsum("mij,mj->mi", Vi, -gl - (Wd.T @ dp).reshape(m, 3))
            step = np.concatenate([dp.reshape(nf, 6)[:, :3].ravel(), dp.reshape(nf, 6)[:, 3:].ravel(), dl.ravel()])
            if not np.isfinite(step).all():
                lam *= 10
                continue
            moved_to = moved(step)
            r1, at1 = residuals(*moved_to)
            c1 = cost(r1)
            if c1 < c0:
                (R, C, X), r, at_point, improved = moved_to, r1, at1, True  # re-linearised here
                lam = max(lam / 3, 1e-6)
                rel = (c0 - c1) / max(c0, 1e-12)
                c0 = c1
                break
            lam *= 10
        if not improved or rel < 1e-4:
            break
    return R, C, X, np.linalg.norm(r, axis=1)


class _GroupSums:
    """Sums of per-observation rows by group (a point, a pose), each in observation order: the
    order, and so the rounding, of the ``scipy.sparse`` product these sums were before, so that
    poses stayed the same to the bit. (``np.add.reduceat`` sums in another order.)"""

    def __init__(self, group: np.ndarray, size: int):
        self.group, self.size, self._bins = np.asarray(group, np.int64), size, {}

    def __call__(self, rows: np.ndarray) -> np.ndarray:
        width = int(np.prod(rows.shape[1:]))
        if width not in self._bins:  # one bin per (group, entry), filled in observation order
            self._bins[width] = (self.group[:, None] * width + np.arange(width)).ravel()
        out = np.bincount(self._bins[width], rows.ravel(), minlength=self.size * width)
        return out.reshape((self.size,) + rows.shape[1:])
