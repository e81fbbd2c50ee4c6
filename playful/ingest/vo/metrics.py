"""Accuracy of estimated poses against ground truth (benchmarks/vo.py and the VO tests).

All metrics count only kept-frame steps whose true camera moves more than
``moving`` (pose units per step) and whose action is valid in both (for the
estimate: both poses valid, in the same segment).

* ``direction``: angle (degrees) between the estimated and true action (the
  translation of ``inv(T_t) @ T_t+1`` in camera t), median and 90th percentile.
* ``scale``: one scale per recording (median of true / estimated step length),
  then the median of ``|s * |a_est| / |a_true| - 1|``.
* ``ate``: RMSE of camera centres after a Sim(3) (Umeyama) alignment, in truth units.
* ``rpe_t``: median ``|s * a_est - a_true|`` per step (truth units); ``rpe_r``:
  median rotation-delta error per step (degrees).
* ``invalid``: fraction of kept frames without a valid estimated pose.

``dir_errors`` and ``scale_errors`` hold the per-step values, for pooling recordings,
and ``step_lengths`` the true length of each of those steps (short steps have the
least parallax, so their directions are the hardest: benchmarks/vo_noise.py bands them).
"""

from __future__ import annotations

import numpy as np

from playful.geometry import relative_actions

__all__ = ["umeyama", "pose_metrics"]


def umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) minimising |dst - (s R src + t)|² over (N, 3) point pairs."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    cov = b.T @ a / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    var = (a ** 2).sum() / len(src)
    s = float(np.trace(np.diag(D) @ S) / var) if var > 0 else 1.0
    return s, R, mu_d - s * R @ mu_s


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.sum(a * b, axis=1) / (na * nb)
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def pose_metrics(T_est: np.ndarray, valid_est: np.ndarray, T_true: np.ndarray, valid_true: np.ndarray,
                 moving: float = 0.01, segment: np.ndarray | None = None) -> dict:
    """Metrics (see the module docstring) of (M, 4, 4) estimated vs true camera-to-world poses;
    ``segment`` (M,): the estimate's segments, whose steps between two are not counted."""
    ve, vt = np.asarray(valid_est, bool), np.asarray(valid_true, bool)
    a_est, r_est = relative_actions(T_est)
    a_true, r_true = relative_actions(T_true)
    step = ve[:-1] & ve[1:] & vt[:-1] & vt[1:]
    if segment is not None:
        segment = np.asarray(segment)
        step &= segment[:-1] == segment[1:]
    moves = step & (np.linalg.norm(a_true, axis=1) > moving)
    out: dict = {"frames": int(len(ve)), "invalid": float(1 - ve.mean()) if len(ve) else 1.0,
                 "steps_moving": int(moves.sum())}
    if moves.sum() < 2:
        return out | {"dir_median": float("nan"), "dir_p90": float("nan"), "scale_median": float("nan"),
                      "ate": float("nan"), "rpe_t": float("nan"), "rpe_r": float("nan")}
    err = _angle_deg(a_est[moves], a_true[moves])
    err = np.where(np.isfinite(err), err, 180.0)  # an estimated zero step has no direction: worst case
    ne, nt = np.linalg.norm(a_est[moves], axis=1), np.linalg.norm(a_true[moves], axis=1)
    pos = ne > 0
    s = float(np.median(nt[pos] / ne[pos])) if pos.any() else 1.0
    both = ve & vt
    ate = float("nan")
    if both.sum() >= 3:
        ss, R, t = umeyama(T_est[both, :3, 3], T_true[both, :3, 3])
        aligned = ss * T_est[both, :3, 3] @ R.T + t
        ate = float(np.sqrt(np.mean(np.sum((aligned - T_true[both, :3, 3]) ** 2, axis=1))))
    rot_err = np.degrees(np.linalg.norm(r_est[step] - r_true[step], axis=1))
    return out | {
        "dir_errors": err, "scale_errors": np.abs(s * ne / nt - 1), "step_lengths": nt,
        "dir_median": float(np.median(err)), "dir_p90": float(np.percentile(err, 90)),
        "scale_median": float(np.median(np.abs(s * ne / nt - 1))),
        "ate": ate, "path_length": float(np.sum(np.linalg.norm(a_true[step], axis=1))),
        "rpe_t": float(np.median(np.linalg.norm(s * a_est[moves] - a_true[moves], axis=1))),
        "rpe_r": float(np.median(rot_err)) if len(rot_err) else float("nan"),
    }
