"""Ideal IMU signals and per-frame orientation quantities, all in the CAMERA frame.

Axes are OpenCV camera axes (x right, y down, z forward); world z is up.

* gyro: body angular velocity ``w`` with ``dR_wc/dt = R_wc [w]x`` (rad/s).
* accel: specific force ``R_wc^T (a_world - g_world)``, ``g_world = (0, 0, -GRAVITY)``;
  at rest it reads +GRAVITY along world up, expressed in camera axes.

The telemetry writer maps these camera-frame quantities to GoPro's IMU axes.
Noise is off unless :func:`add_imu_noise` is called.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable

import numpy as np

from playful.geometry import matrix_to_quat, matrix_to_rotvec

if TYPE_CHECKING:
    from playful.synth.trajectory import Episode

GRAVITY = 9.80665  # m/s^2, standard gravity
G_WORLD = np.array([0.0, 0.0, -GRAVITY])


def specific_force(R_wc: np.ndarray, acc_world: np.ndarray) -> np.ndarray:
    """(M, 3, 3) rotations and (M, 3) world accelerations -> (M, 3) accelerometer reading."""
    return np.einsum("mji,mj->mi", R_wc, acc_world - G_WORLD)


def gyro_from_euler(R_wc: np.ndarray, euler: np.ndarray, euler_rate: np.ndarray) -> np.ndarray:
    """Body angular velocity (M, 3) for ``R_wc = Rz(yaw) @ R_LEVEL @ Rx(-pitch) @ Rz(roll)``.

    ``euler`` and ``euler_rate`` are (M, 3) (yaw, pitch, roll) and their time
    derivatives, the convention of ``trajectory.camera_rotation``. From
    ``R^T dR = C^T B^T (A^T dA) B C + C^T (B^T dB) C + C^T dC`` with A = Rz(yaw),
    B = R_LEVEL Rx(-pitch), C = Rz(roll):
    ``w = yaw' R^T e_z - pitch' Rz(roll)^T e_x + roll' e_z``.
    """
    roll = euler[:, 2]
    d_yaw, d_pitch, d_roll = euler_rate[:, 0], euler_rate[:, 1], euler_rate[:, 2]
    w = d_yaw[:, None] * R_wc[:, 2, :]  # R^T e_z is the third row of R
    w[:, 0] -= d_pitch * np.cos(roll)
    w[:, 1] += d_pitch * np.sin(roll)
    w[:, 2] += d_roll
    return w


def gyro_by_differences(rotation_at: Callable[[np.ndarray], np.ndarray], times: np.ndarray,
                        dt: float = 1e-4) -> np.ndarray:
    """Body rates (M, 3) by central differences on the SO(3) log: log(R(t-dt)^T R(t+dt)) / 2dt.

    An independent check of analytic gyro; ``rotation_at`` maps (M,) times to (M, 3, 3).
    """
    times = np.asarray(times, dtype=np.float64)
    before, after = rotation_at(times - dt), rotation_at(times + dt)
    return matrix_to_rotvec(np.swapaxes(before, -1, -2) @ after) / (2 * dt)


def frame_orientation_relative_to_start(episode: "Episode") -> np.ndarray:
    """(N, 4) xyzw quaternions of R_c0_ci, camera i's rotation relative to camera 0.

    Frame 0 is the identity (w = 1). Signs are chosen continuous from frame to frame
    (q and -q are the same rotation), so the track never jumps.
    """
    R = episode.T_wc[:, :3, :3]
    q = matrix_to_quat(np.swapaxes(R[:1], -1, -2) @ R)
    flips = np.einsum("ni,ni->n", q[1:], q[:-1]) < 0
    sign = np.concatenate([[1.0], np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)])
    return q * sign[:, None]


def gravity_in_camera(episode: "Episode") -> np.ndarray:
    """(N, 3) unit vector of the direction of gravity (world -z) in each frame's camera axes."""
    return -episode.T_wc[:, 2, :3].copy()  # R^T (0, 0, -1) = minus the third row of R


def add_imu_noise(gyro: np.ndarray, accel: np.ndarray, rng: np.random.Generator, *,
                  gyro_noise: float = 0.0, accel_noise: float = 0.0,
                  gyro_bias: float = 0.0, accel_bias: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Noisy copies of (M, 3) gyro and accel; every term is off (0) by default.

    ``*_noise`` is the white-noise standard deviation per sample (rad/s, m/s^2);
    ``*_bias`` the standard deviation of one constant bias per axis. Values like a
    consumer MEMS IMU at 200 Hz: gyro_noise=0.003, gyro_bias=0.002, accel_noise=0.03,
    accel_bias=0.05.
    """
    g = gyro + rng.normal(0.0, gyro_bias, 3) + rng.normal(0.0, gyro_noise, gyro.shape)
    a = accel + rng.normal(0.0, accel_bias, 3) + rng.normal(0.0, accel_noise, accel.shape)
    return g, a
