"""Actions of kept frames: the relative pose from frame t to frame t+1, and its normalisation.

The action of frame t is the translation of ``inv(T_wc[t]) @ T_wc[t+1]`` (camera
t+1's centre in camera t's frame; ``geometry.relative_actions``) plus the rotation
delta as a rotation vector. It is valid only when both poses are valid (and, for VO,
in the same segment: poses after a re-initialisation are not comparable with those
before), so the last frame never has one; every field is NaN where not valid, so an
invalid action can never pass for a zero motion.

Normalisations (``ACTION_NORMS``, the ``--action-norm`` strings):

* ``run-max``: divide by a robust maximum of the recording's valid translation
  norms: the ``RUN_MAX_PERCENTILE`` (98th) percentile of the norms of the steps
  that move (longer than ``ZERO_STEP``), linearly interpolated. One outlier step
  (a visual-odometry glitch) then cannot shrink every other action; the few steps
  above the percentile have norms a little over 1. With fewer than
  ``1 / (1 - p)`` moving steps this is close to the plain maximum. Monocular VO
  poses have an unknown scale per recording, which this normalisation removes.
  A recording with no valid step, or none that moves, keeps scale 1 (no division by zero).
* ``unit``: each step divided by its own norm (a direction); a step shorter than
  ``ZERO_STEP`` stays the zero vector. ``scale`` is 1 since there is no one divisor.
* ``none``: the raw translation, scale 1.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from playful.geometry import relative_actions

log = logging.getLogger(__name__)

__all__ = ["Actions", "ACTION_NORMS", "RUN_MAX_PERCENTILE", "ZERO_STEP", "compute_actions"]

# run-max divides by this percentile of the moving steps' norms: a robust maximum.
RUN_MAX_PERCENTILE = 98.0
# Steps shorter than this (metres or SfM units) count as no motion: no direction to normalise.
ZERO_STEP = 1e-12


@dataclass(frozen=True)
class Actions:
    action: np.ndarray      # (M, 3) normalised translation, NaN where not valid
    raw_action: np.ndarray  # (M, 3) translation of inv(T_wc[t]) @ T_wc[t+1] in camera t, NaN where not valid
    rot_delta: np.ndarray   # (M, 3) rotation vector of the same relative pose, NaN where not valid
    valid: np.ndarray       # (M,) bool: poses t and t+1 both valid
    scale: float            # the divisor of the run-max normalisation (robust maximum; 1.0 otherwise)


def _run_max(raw: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, float]:
    norms = np.linalg.norm(raw[valid], axis=1)
    norms = norms[norms > ZERO_STEP]
    peak = float(np.percentile(norms, RUN_MAX_PERCENTILE)) if norms.size else 0.0
    scale = peak if peak > ZERO_STEP else 1.0
    return raw / scale, scale


def _unit(raw: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, float]:
    norms = np.linalg.norm(raw, axis=1, keepdims=True)
    moving = norms > ZERO_STEP
    return np.where(moving, raw / np.where(moving, norms, 1.0), np.where(np.isnan(norms), np.nan, 0.0)), 1.0


def _none(raw: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, float]:
    return raw.copy(), 1.0


ACTION_NORMS: dict[str, Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, float]]] = {
    "run-max": _run_max,
    "unit": _unit,
    "none": _none,
}


def compute_actions(T_wc: np.ndarray, valid: np.ndarray, *, norm: str = "run-max",
                    segment: np.ndarray | None = None) -> Actions:
    """Actions of M kept frames from their (M, 4, 4) camera-to-world poses and (M,) validity.

    ``segment`` (M,): where poses come in segments that are not comparable (VO
    re-initialisations), a step between two segments is not valid.
    """
    normalise = ACTION_NORMS.get(norm)
    if normalise is None:
        raise ValueError(f"unknown action normalisation {norm!r}; valid: {', '.join(ACTION_NORMS)}")
    T_wc = np.asarray(T_wc, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    M = len(valid)
    if T_wc.shape != (M, 4, 4):
        raise ValueError(f"T_wc has shape {T_wc.shape}, expected ({M}, 4, 4) to match valid")
    step_valid = np.zeros(M, dtype=bool)
    raw = np.full((M, 3), np.nan)
    rot = np.full((M, 3), np.nan)
    if M >= 2:
        step_valid[:-1] = valid[:-1] & valid[1:]
        if segment is not None:
            segment = np.asarray(segment)
            if segment.shape != (M,):
                raise ValueError(f"segment has shape {segment.shape}, expected ({M},) to match valid")
            step_valid[:-1] &= segment[:-1] == segment[1:]
        translation, rotvec = relative_actions(T_wc)  # (M-1, 3) each
        raw[:-1] = np.where(step_valid[:-1, None], translation, np.nan)
        rot[:-1] = np.where(step_valid[:-1, None], rotvec, np.nan)
    action, scale = normalise(raw, step_valid)
    log.debug("actions: %d of %d valid, norm %s, scale %.6g", int(step_valid.sum()), M, norm, scale)
    return Actions(action, raw, rot, step_valid, scale)
