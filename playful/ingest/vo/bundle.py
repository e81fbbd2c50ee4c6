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
tiny (2 x 6), so numpy's cost is per call, not per flop. They are formed in numba's
compiled kernels (``kernels``: one loop over the observations, the GIL released),
or, where they cannot be used (``compiled``), in numpy (``_NumpyBlocks``: one
batched product gives them all; the centre's step is taken with the sign that makes
its Jacobian the point's). Both give the same adjustment but for rounding. The
pose-point coupling is a dense (6 poses x 3 points) matrix: for the VO's windows (at
most ``VOTuning.ba_window`` poses, a few hundred points) BLAS forms the Schur
complement faster than a sparse product would, and on the long windows it takes
only the band of pose pairs that share points (``_bands``). What is left is mostly
the Schur product and the solve. No scipy: its import alone would be a noticeable
share of a short no-IMU ingest, and its general least-squares solvers converge too
slowly on these problems.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from playful.ingest.vo import compiled as _compiled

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
                  along: float = 0.1, compiled: bool | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Refine (n, 3, 3) rotations R, (n, 3) centres C of the poses where ``free`` and all (m, 3)
    points X from observations ``obs[k]`` (normalised) of point ``pt[k]`` in camera ``cam[k]``.

    ``normals[k]``, where non-zero, is the unit normal of the edge observation k lies on: its
    error along the edge counts by ``along`` only (a KLT point there slides; the residual is
    whitened by ``along I + (1 - along) n n^T``, a point-on-line constraint where ``along`` = 0).

    Poses not free fix the gauge (at least one must be fixed; the scale is left where the
    damped steps keep it). A camera observes a point at most once. At most ``iterations``
    accepted steps. Observations in camera order (the VO's windows) sum their pose blocks by
    runs; any order works. ``compiled``: the per-observation work in numba's kernels
    (``kernels``; the same method, to rounding), else in numpy; None: where they can be used
    (``compiled.kernels``). Returns (R, C, X, per-observation pixel error, whitened as the edge normals say).
    """
    n, m, k = len(R), len(X), len(obs)
    cam, pt = np.ascontiguousarray(cam, np.int64), np.ascontiguousarray(pt, np.int64)
    if k and np.bincount(cam * m + pt, minlength=n * m).max() > 1:
        raise ValueError("bundle adjustment: a camera observes a point more than once")
    R, C, X = (np.ascontiguousarray(a, np.float64) for a in (R, C, X))
    lay = _layout(cam, pt, free, n, m)
    use = _compiled.kernels() if compiled is None else (_compiled.kernels(required=True) if compiled else None)
    blocks = (_CompiledBlocks(use, cam, pt, obs, normals, along, f, huber_px, lay.cs, lay.col, lay.nf, m)
              if use is not None
              else _NumpyBlocks(cam, pt, obs, normals, along, f, huber_px, lay.cs, lay.ho, lay.col, lay.nf, m))

    # Levenberg-Marquardt, iteratively reweighted for Huber; the points are eliminated (Schur
    # complement, 3x3 blocks), leaving a dense system of the free poses' 6 parameters each.
    # Each accepted step moves R, C, X, so the parameters are always zero where the system is formed
    c0, point = blocks.evaluate(R, C, X)
    lam = 1e-3
    for _ in range(iterations):
        system = blocks.linearise(point)
        improved = False
        for _ in range(6):
            step = _damped_step(blocks, system, lam, lay, m)
            if step is None:
                lam *= 10
                continue
            moved_to = _moved(R, C, X, lay, step)
            c1, point1 = blocks.evaluate(*moved_to)
            if c1 < c0:
                (R, C, X), point, improved = moved_to, point1, True  # re-linearised here
                lam = max(lam / 3, 1e-6)
                rel = (c0 - c1) / max(c0, 1e-12)
                c0 = c1
                break
            lam *= 10
        if not improved or rel < 1e-4:
            break
    return R, C, X, blocks.error(point)


class _Layout(NamedTuple):
    """Where the free poses sit in the reduced system, and how its Schur product is banded."""

    fi: np.ndarray  # (nf,) indices of the free poses
    nf: int
    cs: np.ndarray  # (k,) pose slot of each observation (-1: fixed)
    ho: np.ndarray  # observations of free poses
    col: np.ndarray  # (m,) each point's column in the coupling
    order: np.ndarray  # the points in column order
    bands: list  # (r0, r1, q0, q1) blocks of the Schur product that can be non-zero
    bi: np.ndarray  # (nf, 6, 6) row indices of each free pose's diagonal block


def _layout(cam: np.ndarray, pt: np.ndarray, free: np.ndarray, n: int, m: int) -> _Layout:
    fi = np.flatnonzero(free)
    slot = np.full(n, -1)
    slot[fi] = np.arange(len(fi))
    nf = len(fi)
    cs = slot[cam]
    # the dense (6 nf, 3 m) pose-point coupling, its columns in ``order``, and the bands of the
    # Schur product (``_bands``); in a short window every pose pair shares points
    ho = np.flatnonzero(cs >= 0)
    if nf < BAND_MIN_POSES:
        col, order, bands = np.arange(m), np.arange(m), [(0, 6 * nf, 0, 3 * m)]
    else:
        col, order, bands = _bands(cs[ho], pt[ho], nf, m)
    bi = (6 * np.arange(nf)[:, None, None] + np.arange(6)[None, :, None]).repeat(6, axis=2)
    return _Layout(fi, nf, cs, ho, col, order, bands, bi)


def _damped_step(blocks, system: tuple, lam: float, lay: _Layout, m: int) -> np.ndarray | None:
    """The step of the damped, point-eliminated normal equations; None where it cannot be solved."""
    U, gp, V, gl, Wd = system
    nf = lay.nf
    dU = np.einsum("nii->ni", U)
    Vi, WVi = blocks.coupling_times_inverse(V, lam)
    S = np.zeros((6 * nf, 6 * nf))
    for r0, r1, q0, q1 in lay.bands:  # (a dsyrk on W chol(V^-1) is no faster, nor a Cholesky solve)
        S[r0:r1, r0:r1] -= WVi[r0:r1, q0:q1] @ Wd[r0:r1, q0:q1].T
    S[lay.bi, np.transpose(lay.bi, (0, 2, 1))] += U + (lam * np.maximum(dU, 1e-9))[:, :, None] * np.eye(6) \
        + 1e-9 * np.eye(6)
    rhs = -gp.ravel() + WVi @ gl[lay.order].ravel()
    try:
        dp = np.linalg.solve(S, rhs)
    except np.linalg.LinAlgError:
        return None
    dl = np.einsum("mij,mj->mi", Vi, -gl - (Wd.T @ dp).reshape(m, 3)[lay.col])
    step = np.concatenate([dp.reshape(nf, 6)[:, :3].ravel(), dp.reshape(nf, 6)[:, 3:].ravel(), dl.ravel()])
    return step if np.isfinite(step).all() else None


def _moved(R: np.ndarray, C: np.ndarray, X: np.ndarray, lay: _Layout, step: np.ndarray) -> tuple:
    """The poses and points after ``step`` (free poses' rotation vectors, minus their centres'
    steps, the points'): the centre's Jacobian is then the point's, and every block is a block of
    one product (``_NumpyBlocks.linearise``)."""
    nf, fi, m = lay.nf, lay.fi, len(X)
    w, c = step[:3 * nf].reshape(nf, 3), step[3 * nf:6 * nf].reshape(nf, 3)
    Rn, Cn = R.copy(), C.copy()
    Rn[fi] = R[fi] @ rotvec_to_matrix(w)
    Cn[fi] = C[fi] - c
    return Rn, Cn, X + step[6 * nf:].reshape(m, 3)


class _NumpyBlocks:
    """The per-observation work in numpy: every block of the normal equations from one batched
    product (the tiny 2 x 6 blocks make numpy's cost per call, not per flop)."""

    def __init__(self, cam, pt, obs, normals, along, f, huber, cs, ho, col, nf, m):
        self.cam, self.pt, self.obs, self.f, self.huber, self.nf, self.m = cam, pt, obs, f, huber, nf, m
        self.ho = ho
        if len(ho) and ho[-1] - ho[0] + 1 == len(ho):
            self.ho = slice(int(ho[0]), int(ho[-1]) + 1)  # held poses' observations first or last: a view, no copy
        # the whitening of the edge observations' residuals (the others' is the identity)
        self.on_edge = np.flatnonzero(np.any(normals != 0, axis=1)) if normals is not None else np.zeros(0, int)
        if len(self.on_edge):
            ne = normals[self.on_edge]
            self.L = along * np.eye(2) + (1 - along) * (ne[:, :, None] * ne[:, None, :])
        self.to_point, self.to_pose = _GroupSums(pt, m), _pose_sums(cs[self.ho], nf)
        self.ptho = pt[self.ho]
        # where each observation's (6, 3) pose-point block lands in the coupling
        self.at = ((6 * cs[self.ho][:, None, None] + np.arange(6)[None, :, None]) * (3 * m)
                   + 3 * col[self.ptho][:, None, None] + np.arange(3)[None, None, :]).ravel()

    def evaluate(self, R, C, X):
        """(cost, the point's residuals and what the Jacobian there needs)."""
        r, at_point = self._residuals(R, C, X)
        e = np.linalg.norm(r, axis=1)  # Huber, on each observation's pixel error
        h = self.huber
        return float(np.sum(np.where(e <= h, 0.5 * e ** 2, h * (e - 0.5 * h)))), (r, at_point)

    def error(self, point):
        return np.linalg.norm(point[0], axis=1)

    def _residuals(self, R, C, X):
        """(k, 2) pixel residuals and the camera-frame points they come from (for the Jacobian there)."""
        Rk = R[self.cam]
        Y = np.einsum("kji,kj->ki", Rk, X[self.pt] - C[self.cam])  # R_cw (X - C)
        z = np.maximum(Y[:, 2], 1e-6)  # behind the camera: a large, finite residual
        r = (Y[:, :2] / z[:, None] - self.obs) * self.f
        if len(self.on_edge):
            r[self.on_edge] = np.einsum("kij,kj->ki", self.L, r[self.on_edge])
        return r, (Rk, Y, z)

    def _jacobian(self, Rk, Y, z):
        """(k, 2, 6) per-observation Jacobian [Jw | Jx]: of the pose's rotation vector w, and of the
        point (and of minus the pose's centre)."""
        f = self.f
        # d projection / d Y (pixels) is [[a, 0, b0], [0, a, b1]]: written out, not as (k, 2, 3) products
        a, b = (f / z)[:, None], -f * Y[:, :2] / (z ** 2)[:, None]
        G = np.empty((len(z), 2, 6))
        # d/dw of R_wc exp([w]): dY/dw = [Y]x, whose rows are (0, -Y2, Y1), (Y2, 0, -Y0), (-Y1, Y0, 0)
        G[:, 0, 0], G[:, 0, 1] = -b[:, 0] * Y[:, 1], a[:, 0] * -Y[:, 2] + b[:, 0] * Y[:, 0]
        G[:, 0, 2] = a[:, 0] * Y[:, 1]
        G[:, 1, 0], G[:, 1, 1] = a[:, 0] * Y[:, 2] - b[:, 1] * Y[:, 1], b[:, 1] * Y[:, 0]
        G[:, 1, 2] = -a[:, 0] * Y[:, 0]
        G[:, 0, 3:] = a * Rk[:, :, 0] + b[:, :1] * Rk[:, :, 2]  # d/dX = P R_cw
        G[:, 1, 3:] = a * Rk[:, :, 1] + b[:, 1:] * Rk[:, :, 2]
        if len(self.on_edge):
            G[self.on_edge] = self.L @ G[self.on_edge]
        return G

    def linearise(self, point):
        """U, gp (free poses), V, gl (points) and the dense coupling Wd of the reweighted system."""
        r, at_point = point
        nf, m, ho = self.nf, self.m, self.ho
        G = self._jacobian(*at_point)
        e = np.linalg.norm(r, axis=1)
        wt = np.where(e <= self.huber, 1.0, self.huber / np.maximum(e, 1e-12))[:, None, None]
        # one product holds every block: Q = G^T w [G | r] is the pose's (6, 6) block and gradient,
        # its last three rows the point's, and its columns 3-5 the pose-point coupling
        Q = np.transpose(G, (0, 2, 1)) @ (wt * np.concatenate([G, r[:, :, None]], axis=2))  # (k, 6, 7)
        V = self.to_point(Q[:, 3:, 3:6]).reshape(m, 3, 3)
        gl = self.to_point(Q[:, 3:, 6])
        U = self.to_pose(Q[ho, :, :6])
        gp = self.to_pose(Q[ho, :, 6])
        self.Wk = Q[ho, :, 3:6]  # (h, 6, 3) pose-point coupling of each observation
        Wd = np.zeros((6 * nf, 3 * m))
        Wd.reshape(-1)[self.at] = self.Wk.ravel()
        self.dV = np.einsum("mii->mi", V)
        return U, gp, V, gl, Wd

    def coupling_times_inverse(self, V, lam):
        """The points' damped inverse blocks Vi, and Wd blockdiag(Vi)."""
        Vi = np.linalg.inv(V + (lam * np.maximum(self.dV, 1e-9))[:, :, None] * np.eye(3) + 1e-9 * np.eye(3))
        WVi = np.zeros((6 * self.nf, 3 * self.m))
        WVi.reshape(-1)[self.at] = (self.Wk @ Vi[self.ptho]).ravel()
        return Vi, WVi


class _CompiledBlocks:
    """The same per-observation work in numba's kernels (``kernels``), into buffers kept for
    the whole adjustment."""

    def __init__(self, kernels, cam, pt, obs, normals, along, f, huber, cs, col, nf, m):
        k = len(cam)
        self.K, self.cam, self.pt = kernels, cam, pt
        self.cs, self.col = np.ascontiguousarray(cs, np.int64), np.ascontiguousarray(col, np.int64)
        self.obs = np.ascontiguousarray(obs, np.float64)
        self.normals = np.zeros((k, 2)) if normals is None else np.ascontiguousarray(normals, np.float64)
        self.along, self.f, self.huber = float(along), float(f), float(huber)
        self.U, self.gp = np.empty((nf, 6, 6)), np.empty((nf, 6))
        self.V, self.gl, self.Vi = np.empty((m, 3, 3)), np.empty((m, 3)), np.empty((m, 3, 3))
        self.Wd, self.WVi = np.empty((6 * nf, 3 * m)), np.empty((6 * nf, 3 * m))

    def evaluate(self, R, C, X):
        err = np.empty(len(self.cam))
        c = self.K.cost(R, C, X, self.cam, self.pt, self.obs, self.normals, self.along, self.f, self.huber, err)
        return c, (R, C, X, err)

    def error(self, point):
        return point[3]

    def linearise(self, point):
        R, C, X, _ = point
        self.K.linearise(R, C, X, self.cam, self.pt, self.obs, self.normals, self.along, self.f, self.huber,
                         self.cs, self.col, self.U, self.gp, self.V, self.gl, self.Wd)
        return self.U, self.gp, self.V, self.gl, self.Wd

    def coupling_times_inverse(self, V, lam):
        self.K.damped_inverse(V, lam, self.Vi)
        self.K.coupling_times_inverse(self.Wd, self.Vi, self.cs, self.pt, self.col, self.WVi)
        return self.Vi, self.WVi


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
