"""Per-pixel camera rays, and which screen rectangle a solid can cover (culling).

Rays follow OpenCV's camera models exactly: pixel (u, v) is a pixel centre and its
ray inverts ``cv2.projectPoints`` (pinhole, k1 k2 p1 p2 k3) or
``cv2.fisheye.projectPoints`` (k1..k4) at (u, v). Culling rectangles are
conservative: a solid is never cut off, only sometimes intersected with a few
more rays than needed.
"""

from __future__ import annotations

import cv2
import numpy as np

from playful.synth.scene import Intrinsics

TILE = 8  # pixels per side of a culling tile
NEAR = 1e-3  # metres; nothing nearer the camera plane than this is drawn by a pinhole camera


def camera_rays(intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) float32 unit ray directions (camera frame) and (H, W) bool validity.

    Pixel (u, v) is the pixel centre, so its ray is the inverse of the camera model
    at (u, v); pixels the model cannot invert (outside a fisheye's circle) are invalid.
    """
    u, v = np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64))
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    if intr.model == "fisheye":
        xyz = _fisheye_rays(intr, uv)
    else:
        xyz = _pinhole_rays(intr, uv)
    valid = np.isfinite(xyz).all(axis=1)
    xyz[~valid] = (0.0, 0.0, 1.0)
    xyz /= np.linalg.norm(xyz, axis=1, keepdims=True)
    shape = (intr.height, intr.width)
    return xyz.reshape(shape + (3,)).astype(np.float32), valid.reshape(shape)


def _pinhole_rays(intr: Intrinsics, uv: np.ndarray) -> np.ndarray:
    K = intr.K
    if not any(intr.dist):
        x, y = (uv[:, 0] - intr.cx) / intr.fx, (uv[:, 1] - intr.cy) / intr.fy
        return np.stack([x, y, np.ones_like(x)], axis=1)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-9)
    dist = np.asarray(intr.dist, dtype=np.float64)
    xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, dist, criteria=crit).reshape(-1, 2)
    xyz = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    # The iteration can converge to a wrong branch far out; keep only rays that map back.
    back, _ = cv2.projectPoints(xyz.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, dist)
    xyz[np.linalg.norm(back.reshape(-1, 2) - uv, axis=1) > 1e-3] = np.nan
    return xyz


def _fisheye_rays(intr: Intrinsics, uv: np.ndarray) -> np.ndarray:
    """Inverts theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8) by Newton's method.

    Solved for the angle itself (not tan theta, as cv2.fisheye.undistortPoints is),
    so rays beyond 90 degrees from the axis are fine.
    """
    k = np.zeros(4)
    k[: len(intr.dist)] = intr.dist[:4]
    a, b = (uv[:, 0] - intr.cx) / intr.fx, (uv[:, 1] - intr.cy) / intr.fy
    theta_d = np.hypot(a, b)
    theta = theta_d.copy()
    for _ in range(30):
        t2 = theta * theta
        f = theta * (1 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3])))) - theta_d
        df = 1 + t2 * (3 * k[0] + t2 * (5 * k[1] + t2 * (7 * k[2] + t2 * 9 * k[3])))
        theta = theta - f / np.where(np.abs(df) > 1e-9, df, 1e-9)
    t2 = theta * theta
    err = np.abs(theta * (1 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3])))) - theta_d)
    df = 1 + t2 * (3 * k[0] + t2 * (5 * k[1] + t2 * (7 * k[2] + t2 * 9 * k[3])))
    ok = (err < 1e-9) & (df > 0) & (theta >= 0) & (theta < np.pi * 0.95)
    scale = np.where(theta_d > 1e-12, np.sin(theta) / np.maximum(theta_d, 1e-12), 1.0)
    xyz = np.stack([a * scale, b * scale, np.cos(theta)], axis=1)
    xyz[~ok] = np.nan
    return xyz


class ScreenCuller:
    """Screen rectangles for solids, from ray cones (any model) and box corners (plain pinhole).

    ``rects`` takes each solid's bounding sphere and, optionally, the 8 corners of a
    bounding box, all in the camera frame. Every tile of ``TILE`` pixels has a cone
    around its rays; a sphere covers the tiles whose cones it meets. For an
    undistorted pinhole camera the projected box corners (clipped at the near plane)
    bound the solid more tightly, and the two rectangles are intersected.
    """

    def __init__(self, rays: np.ndarray, intr: Intrinsics, tile: int = TILE):
        h, w = rays.shape[:2]
        self.ny, self.nx, self.tile, self.h, self.w = -(-h // tile), -(-w // tile), tile, h, w
        pad = np.pad(rays, ((0, self.ny * tile - h), (0, self.nx * tile - w), (0, 0)), mode="edge")
        blocks = pad.reshape(self.ny, tile, self.nx, tile, 3).transpose(0, 2, 1, 3, 4).reshape(-1, tile * tile, 3)
        axis = blocks.astype(np.float64).mean(axis=1)
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        self.axes = axis  # (T, 3)
        cos = np.einsum("tpk,tk->tp", blocks.astype(np.float64), axis)
        self.half_angle = float(np.arccos(np.clip(cos.min(), -1, 1))) + 1e-3
        self.pinhole = None if intr.model != "pinhole" or any(intr.dist) else (intr.fx, intr.fy, intr.cx, intr.cy)

    def rects(self, centres: np.ndarray, radii: np.ndarray, corners: np.ndarray | None = None) -> list:
        """(P, 3), (P,), optional (P, 8, 3) -> per solid (r0, r1, c0, c1) pixel rectangle, or None if unseen."""
        r0, r1, c0, c1, seen = self._sphere_rects(centres, radii)
        if self.pinhole is not None and corners is not None and len(corners):
            b0, b1, d0, d1, bseen = self._box_rects(corners)
            r0, r1, c0, c1 = np.maximum(r0, b0), np.minimum(r1, b1), np.maximum(c0, d0), np.minimum(c1, d1)
            seen &= bseen & (r1 > r0) & (c1 > c0)
        return [(int(r0[k]), int(r1[k]), int(c0[k]), int(c1[k])) if seen[k] else None for k in range(len(radii))]

    def _sphere_rects(self, centres: np.ndarray, radii: np.ndarray):
        dist = np.linalg.norm(centres, axis=1)
        inside = dist <= radii
        alpha = np.arcsin(np.clip(radii / np.maximum(dist, 1e-9), 0, 1)) + self.half_angle
        cos = (self.axes @ centres.T) / np.maximum(dist, 1e-9)  # (T, P)
        hits = ((cos >= np.cos(np.minimum(alpha, np.pi))) | inside).reshape(self.ny, self.nx, -1)
        rows, cols = hits.any(axis=1), hits.any(axis=0)  # (ny, P), (nx, P)
        t = self.tile
        r0, r1 = rows.argmax(axis=0) * t, np.minimum(self.h, (self.ny - rows[::-1].argmax(axis=0)) * t)
        c0, c1 = cols.argmax(axis=0) * t, np.minimum(self.w, (self.nx - cols[::-1].argmax(axis=0)) * t)
        return r0, r1, c0, c1, rows.any(axis=0)

    def _box_rects(self, corners: np.ndarray):
        """Exact bounds of boxes (P, 8, 3) under an undistorted pinhole, clipped at z = NEAR."""
        fx, fy, cx, cy = self.pinhole
        a, b = corners[:, _EDGES[:, 0]], corners[:, _EDGES[:, 1]]  # (P, 12, 3) edge ends
        za, zb = a[..., 2:], b[..., 2:]
        with np.errstate(divide="ignore", invalid="ignore"):
            cross = np.clip((NEAR - za) / (zb - za), 0, 1)
        cut = a + cross * (b - a)  # where an edge crosses z = NEAR (or an end when it does not)
        pts = np.concatenate([corners, cut], axis=1)  # (P, 20, 3)
        front = pts[..., 2] >= NEAR * 0.999
        z = np.maximum(pts[..., 2], NEAR * 0.999)
        u, v = fx * pts[..., 0] / z + cx, fy * pts[..., 1] / z + cy
        seen = front.any(axis=1)
        lo_u, hi_u = np.where(front, u, np.inf).min(axis=1), np.where(front, u, -np.inf).max(axis=1)
        lo_v, hi_v = np.where(front, v, np.inf).min(axis=1), np.where(front, v, -np.inf).max(axis=1)
        # Pixel centres are integers; a ray at u >= lo_u - 1 may still touch the solid's edge.
        c0 = np.clip(np.floor(lo_u) - 1, 0, self.w).astype(int)
        c1 = np.clip(np.ceil(hi_u) + 2, 0, self.w).astype(int)
        r0 = np.clip(np.floor(lo_v) - 1, 0, self.h).astype(int)
        r1 = np.clip(np.ceil(hi_v) + 2, 0, self.h).astype(int)
        return r0, r1, c0, c1, seen


def box_corners(half: tuple[float, float, float]) -> np.ndarray:
    """(8, 3) corners of an axis-aligned box of half extents ``half``, in the order _EDGES uses."""
    s = np.array([[(i >> 0) & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], np.float64) * 2 - 1
    return s * np.asarray(half, dtype=np.float64)


_EDGES = np.array([(i, i | (1 << k)) for i in range(8) for k in range(3) if not i & (1 << k)])
