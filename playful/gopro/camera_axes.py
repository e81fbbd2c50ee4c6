"""GoPro IMU, CORI and GRAV axes expressed in the OpenCV camera frame (x right, y down, z forward).

What the reference parser (gpmf-parser, after ORIN/ORIO or MTRX) returns:

* **ACCL, GYRO** are in the HERO5 order ``(Z, X, Y)`` of GoPro's IMU axes, and
  ORIO is always "ZXY" on cameras that write ORIN (gpmf-parser issue #165). With
  the camera upright and the lens forward: **Z = up, X = left, Y = back**, a
  right-handed frame, so ``cv = (-X, -Z, -Y) = (-v[1], -v[0], -v[2])``. ACCL is
  specific force: at rest it reads +9.8 m/s² along "up" (cv y = -9.8).
* **GRAV** is already a unit vector in the OpenCV camera frame, pointing along
  gravity (down): about (0, 1, 0) when upright; it equals -ACCL/|ACCL| low-passed.
* **CORI** ``(w, x, y, z)`` with its vector part read in OpenCV camera axes is the
  rotation *world -> camera*, the world being the camera frame at capture start
  (CORI starts at identity). Camera-to-world (``T_wc``) is its conjugate.
* **IORI** is the image orientation relative to the body; the stabilised video
  image follows CORI ⊗ IORI.

How this was established (tests/gopro/test_telemetry.py re-checks it):

1. Z = up: ACCL Z ≈ +9.7 m/s² in every fixture (issue #132: "positive gravity is
   correct"); in karma.mp4 (HERO5 on a gimbal) horizontal image flow is +185 px/s
   per rad/s of GYRO Z, the sign of a right-handed yaw about "up".
2. Y = back: karma.mp4's drone log (LNED velocity, ATTD yaw) gives its forward
   acceleration; ACCL Y = -1.03 x that (r = -0.96) (issue #100: "Y points backwards").
3. X = left: follows from a right-handed frame; karma's weak lateral signal agrees
   (ACCL X vs rightward acceleration: slope -1.3, r = -0.33).
4. CORI: integrating GYRO mapped as above (q_next = exp(-w dt) ⊗ q) reproduces
   max-heromode's CORI to 0.3° mean / 1.1° max over 10 s. Rotating GRAV(0) by
   R(CORI) predicts GRAV(t) to 1.7° mean / 3.3° max (the inverse: 28° max).
5. GRAV: the best signed permutation of low-passed ACCL is (X, Z, Y) / |ACCL|,
   1.9° mean error; component correlations 0.88, 0.88, 0.73.

Confidence: high for Z and Y, CORI and GRAV; medium-high for the sign of X (it
rests on right-handedness and on CORI/GRAV consistency, not on a strong lateral
signal). IORI: the stabilised image of max-heromode.mp4 follows CORI ⊗ IORI; visual
odometry's rotation deltas match it within a median 0.10°, against 1.7° for CORI
alone (tests/ingest/vo/test_visual_only.py). Not checked: MAGN (MAX writes 4 elements, no ORIN).
Old firmware without ORIN (hero6.raw) is returned in raw order; GoPro documents
HERO6 as "Y,-X,Z" (ORIN "YxZ") and Fusion as "-Y,X,Z" (ORIN "yXZ"): pass that as
``raw_order`` to :func:`imu_to_opencv`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["OPENCV_FROM_GOPRO", "imu_to_opencv", "opencv_to_imu", "grav_to_opencv",
           "cori_to_world_from_camera", "cori_from_world_from_camera"]

# (3, 3): v_cv = OPENCV_FROM_GOPRO @ v for v in reference (Z, X, Y) order.
OPENCV_FROM_GOPRO = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def _order_matrix(raw_order: str) -> np.ndarray:
    """ZXY-from-raw matrix for a raw data order such as "YxZ" (lower case = negated)."""
    if len(raw_order) != 3 or sorted(raw_order.upper()) != ["X", "Y", "Z"]:
        raise ValueError(f"raw_order {raw_order!r} must order X, Y, Z, e.g. 'YxZ'")
    m = np.zeros((3, 3))
    for col, ch in enumerate(raw_order):
        m["ZXY".index(ch.upper()), col] = 1.0 if ch.isupper() else -1.0
    return m


def imu_to_opencv(values: np.ndarray, *, raw_order: str | None = None) -> np.ndarray:
    """(N, 3) ACCL or GYRO as the reference parser returns them -> OpenCV camera frame.

    ``raw_order`` is for files whose STRM lacks ORIN/ORIO and whose data are not in
    the HERO5 order, e.g. "YxZ" for HERO6 firmware that predates ORIN.
    """
    v = np.asarray(values, dtype=np.float64)
    m = OPENCV_FROM_GOPRO if raw_order is None else OPENCV_FROM_GOPRO @ _order_matrix(raw_order)
    return v @ m.T


def opencv_to_imu(values: np.ndarray) -> np.ndarray:
    """(N, 3) OpenCV-frame ACCL/GYRO -> the (Z, X, Y) order a GoPro file carries (writer side)."""
    return np.asarray(values, dtype=np.float64) @ OPENCV_FROM_GOPRO  # inverse = transpose


def grav_to_opencv(grav: np.ndarray) -> np.ndarray:
    """(N, 3) GRAV -> unit gravity direction (pointing down) in the OpenCV camera frame."""
    g = np.asarray(grav, dtype=np.float64)
    return g / np.linalg.norm(g, axis=-1, keepdims=True)


def cori_to_world_from_camera(cori_wxyz: np.ndarray) -> np.ndarray:
    """(N, 4) CORI (w, x, y, z) -> camera-to-world quaternions (qx, qy, qz, qw).

    World is the OpenCV camera frame at capture start; the result is the
    rotation of ``T_wc`` in this project's scalar-last order.
    """
    q = np.asarray(cori_wxyz, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    out = np.concatenate([-q[..., 1:4], q[..., 0:1]], axis=-1)  # conjugate, scalar last
    return np.where(out[..., 3:4] < 0, -out, out)


def cori_from_world_from_camera(q_wc_xyzw: np.ndarray) -> np.ndarray:
    """(N, 4) camera-to-world (qx, qy, qz, qw), world = first camera -> CORI (w, x, y, z)."""
    q = np.asarray(q_wc_xyzw, dtype=np.float64)
    return np.concatenate([q[..., 3:4], -q[..., 0:3]], axis=-1)
