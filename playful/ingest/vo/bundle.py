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
blocks), leaving a dense system in the free poses.

Where the time goes, and why it is written so: the per-observation blocks are
tiny (2 x 6) and numpy's cost is per call, so one batched product gives them all
(the centre's step is taken with the sign that makes its Jacobian the point's).
The pose-point coupling is a dense (6 poses x 3 points) matrix: for the VO's
windows (at most ``refine.BA_WINDOW`` poses, a few hundred points) BLAS forms the
Schur complement faster than a ``scipy.sparse`` product, and on the long windows
it takes only the band of pose pairs that share points (``_bands``). The block
sums are ``np.bincount`` s and ``np.add.reduceat`` s: no scipy, whose import
alone cost a third of a second of each no-IMU ingest. (``scipy.optimize.least_squares``
with LSMR converged too slowly on these problems; its sparse direct solve on the
full system was slower.) On the captured windows of ``max-heromode.mp4`` this takes
0.82x (tracking's 20-pose windows) and 0.72x (the refinement's 60) the time of the
separate products and the full dense Schur product it replaced.
"""

from __future__ import annotations

import numpy as np

__all__ = ["bundle_adjust", "rotvec_to_matrix"]

BAND_POINTS = 32     # points per run of the banded Schur product (``_bands``)
BAND_MIN_POSES = 24  # free poses from which the Schur product is banded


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
    accepted steps. Observations in camera order (the VO's windows) sum their pose blocks by
    runs; any order works. Returns (R, C, X, per-observation pixel error, whitened as the edge
    normals say).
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
    if len(ho) and ho[-1] - ho[0] + 1 == len(ho):
        ho = slice(int(ho[0]), int(ho[-1]) + 1)  # held poses' observations first or last: a view, no copy

    # the whitening of the edge observations' residuals (the others' is the identity)
    on_edge = np.flatnonzero(np.any(normals != 0, axis=1)) if normals is not None else np.zeros(0, int)
    if len(on_edge):
        ne = normals[on_edge]
        L = along * np.eye(2) + (1 - along) * (ne[:, :, None] * ne[:, None, :])

    def moved(step):
        """The poses and points after ``step`` (free poses' rotation vectors, minus their centres'
        steps, the points'): the centre's Jacobian is then the point's, and every block is a block of
        one product (see below)."""
        w, c = step[:3 * nf].reshape(nf, 3), step[3 * nf:6 * nf].reshape(nf, 3)
        Rn, Cn = R.copy(), C.copy()
        Rn[fi] = R[fi] @ rotvec_to_matrix(w)
        Cn[fi] = C[fi] - c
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

    def jacobian(Rk, Y, z):
        """(k, 2, 6) per-observation Jacobian [Jw | Jx]: of the pose's rotation vector w, and of the
        point (and of minus the pose's centre)."""
        # d projection / d Y (pixels) is [[a, 0, b0], [0, a, b1]]: written out, not as (k, 2, 3) products
        a, b = (f / z)[:, None], -f * Y[:, :2] / (z ** 2)[:, None]
        G = np.empty((k, 2, 6))
        # d/dw of R_wc exp([w]): dY/dw = [Y]x, whose rows are (0, -Y2, Y1), (Y2, 0, -Y0), (-Y1, Y0, 0)
        G[:, 0, 0], G[:, 0, 1], G[:, 0, 2] = -b[:, 0] * Y[:, 1], a[:, 0] * -Y[:, 2] + b[:, 0] * Y[:, 0], a[:, 0] * Y[:, 1]
        G[:, 1, 0], G[:, 1, 1], G[:, 1, 2] = a[:, 0] * Y[:, 2] - b[:, 1] * Y[:, 1], b[:, 1] * Y[:, 0], -a[:, 0] * Y[:, 0]
        G[:, 0, 3:] = a * Rk[:, :, 0] + b[:, :1] * Rk[:, :, 2]  # d/dX = P R_cw
        G[:, 1, 3:] = a * Rk[:, :, 1] + b[:, 1:] * Rk[:, :, 2]
        if len(on_edge):
            G[on_edge] = L @ G[on_edge]
        return G

    def cost(r):  # Huber, on each observation's pixel error
        e = np.linalg.norm(r, axis=1)
        return float(np.sum(np.where(e <= huber_px, 0.5 * e ** 2, huber_px * (e - 0.5 * huber_px))))

    # Levenberg-Marquardt, iteratively reweighted for Huber; the points are eliminated (Schur
    # complement, 3x3 blocks), leaving a dense system of the free poses' 6 parameters each.
    # Each accepted step moves R, C, X, so the parameters are always zero where the system is formed
    r, at_point = residuals(R, C, X)
    c0 = cost(r)
    lam = 1e-3
    to_point, to_pose = _GroupSums(pt, m), _pose_sums(cs[ho], nf)
    # the dense (6 nf, 3 m) pose-point coupling, its columns in ``order``, and the bands of the
    # Schur product (``_bands``); in a short window every pose pair shares points
    if nf < BAND_MIN_POSES:
        col, order, bands = np.arange(m), np.arange(m), [(0, 6 * nf, 0, 3 * m)]
    else:
        col, order, bands = _bands(cs[ho], pt[ho], nf, m)
    # where each observation's (6, 3) pose-point block lands in the coupling
    at = ((6 * cs[ho][:, None, None] + np.arange(6)[None, :, None]) * (3 * m)
          + 3 * col[pt[ho]][:, None, None] + np.arange(3)[None, None, :]).ravel()
    bi = (6 * np.arange(nf)[:, None, None] + np.arange(6)[None, :, None]).repeat(6, axis=2)
    for _ in range(iterations):
        G = jacobian(*at_point)
        e = np.linalg.norm(r, axis=1)
        wt = np.where(e <= huber_px, 1.0, huber_px / np.maximum(e, 1e-12))[:, None, None]
        # one product holds every block: Q = G^T w [G | r] is the pose's (6, 6) block and gradient,
        # its last three rows the point's, and its columns 3-5 the pose-point coupling
        Q = np.transpose(G, (0, 2, 1)) @ (wt * np.concatenate([G, r[:, :, None]], axis=2))  # (k, 6, 7)
        V = to_point(Q[:, 3:, 3:6]).reshape(m, 3, 3)
        gl = to_point(Q[:, 3:, 6])
        U = to_pose(Q[ho, :, :6])
        gp = to_pose(Q[ho, :, 6])
        Wk = Q[ho, :, 3:6]  # (h, 6, 3) pose-point coupling of each observation
        Wd = np.zeros((6 * nf, 3 * m))
        Wd.reshape(-1)[at] = Wk.ravel()
        dU = np.einsum("nii->ni", U)
        dV = np.einsum("mii->mi", V)
        improved = False
        for _ in range(6):
            Vi = np.linalg.inv(V + (lam * np.maximum(dV, 1e-9))[:, :, None] * np.eye(3) + 1e-9 * np.eye(3))
            WVi = np.zeros((6 * nf, 3 * m))
            WVi.reshape(-1)[at] = (Wk @ Vi[pt[ho]]).ravel()
            S = np.zeros((6 * nf, 6 * nf))
            for r0, r1, q0, q1 in bands:  # (dsyrk on W chol(V^-1) was no faster, nor a Cholesky solve below)
                S[r0:r1, r0:r1] -= WVi[r0:r1, q0:q1] @ Wd[r0:r1, q0:q1].T
            S[bi, np.transpose(bi, (0, 2, 1))] += U + (lam * np.maximum(dU, 1e-9))[:, :, None] * np.eye(6) \
                + 1e-9 * np.eye(6)
            rhs = -gp.ravel() + WVi @ gl[order].ravel()
            try:
                dp = np.linalg.solve(S, rhs)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            dl = np.einsum("mij,mj->mi", Vi, -gl - (Wd.T @ dp).reshape(m, 3)[col])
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


def _bands(cs: np.ndarray, pt: np.ndarray, nf: int, m: int):
    """(column of each point, the points in column order, bands) of the dense pose-point coupling,
    given each observation's free-pose slot ``cs`` and point ``pt``.

    The columns hold the points so that a run of columns is seen by a run of poses; each band
    ``(first row, end row, first column, end column)`` is one run's part of the Schur product, so
    it takes only the pose pairs that share points: a track lives 10-20 frames of a 60-pose window
    (on the benchmark's windows, a third of the dense product's flops). Long tracks (far points,
    seen by most poses) couple every pose: one run of their own; the others by their middle, in
    runs of ``BAND_POINTS``."""
    first, last = np.full(m, nf, np.int64), np.full(m, -1, np.int64)
    np.minimum.at(first, pt, cs)
    np.maximum.at(last, pt, cs)
    long_track = (last - first) > nf // 2
    order = np.lexsort((first + last, ~long_track))
    col = np.empty(m, np.int64)
    col[order] = np.arange(m)
    n_long = int(long_track.sum())
    bands = []
    for p0, p1 in [(0, n_long)] + [(p, min(p + BAND_POINTS, m)) for p in range(n_long, m, BAND_POINTS)]:
        run = order[p0:p1]
        lo, hi = (int(first[run].min()), int(last[run].max()) + 1) if len(run) else (0, 0)
        if hi > lo:  # a run of points that no free pose sees has no band
            bands.append((6 * lo, 6 * hi, 3 * p0, 3 * p1))
    return col, order, bands


def _pose_sums(group: np.ndarray, size: int):
    """Sums by pose: by runs where the observations come in pose order (the VO's windows), else by bins."""
    group = np.asarray(group, np.int64)
    return _RunSums(group, size) if np.all(group[1:] >= group[:-1]) else _GroupSums(group, size)


class _RunSums:
    """Sums of per-observation rows by group, where each group's rows come in one run: ``np.add.reduceat``
    on the rows as they are (a view needs no copy)."""

    def __init__(self, group: np.ndarray, size: int):
        self.size = size
        self.starts = np.flatnonzero(np.r_[True, group[1:] != group[:-1]]) if len(group) else np.zeros(0, np.int64)
        self.groups = group[self.starts]

    def __call__(self, rows: np.ndarray) -> np.ndarray:
        out = np.zeros((self.size,) + rows.shape[1:])
        if len(self.starts):
            out[self.groups] = np.add.reduceat(rows, self.starts, axis=0)
        return out


class _GroupSums:
    """Sums of per-observation rows by group (a point, or a pose where the observations come in no
    pose order), each group's rows added in observation order: ``np.bincount``, one bin per (group,
    entry), so the rows need not be sorted."""

    def __init__(self, group: np.ndarray, size: int):
        self.group, self.size, self._bins = np.asarray(group, np.int64), size, {}

    def __call__(self, rows: np.ndarray) -> np.ndarray:
        width = int(np.prod(rows.shape[1:]))
        if width not in self._bins:  # one bin per (group, entry), filled in observation order
            self._bins[width] = (self.group[:, None] * width + np.arange(width)).ravel()
        out = np.bincount(self._bins[width], rows.ravel(), minlength=self.size * width)
        return out.reshape((self.size,) + rows.shape[1:])
