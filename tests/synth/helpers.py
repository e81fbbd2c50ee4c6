"""Shared test scenes and measurements for the synth tests: motion scenes, marker projection and detection."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from playful.synth.scene import Intrinsics, Material, Primitive, Scene, translation_pose

GREY = Material((0.5, 0.5, 0.5))
TABLE_TOP = 0.75


def room_scene(cube=(2.1, 2.3), can=(2.3, 2.6), target=(1.8, 2.7), cube_yaw=0.3) -> Scene:
    """A 6 x 5 m room: a table (top 0.75 m), a tall shelf, a rug, a cube and a can on the table."""
    table = Primitive("table", "box", (0.6, 0.4, TABLE_TOP / 2), GREY, translation_pose(2.0, 2.5, TABLE_TOP / 2))
    shelf = Primitive("shelf", "box", (0.4, 0.2, 0.9), GREY, translation_pose(5.0, 4.4, 0.9))
    rug = Primitive("rug", "disk", (0.8, 0.8, 0.0), GREY, translation_pose(4.0, 1.5, 0.005))
    objects = (Primitive("cube", "box", (0.03, 0.03, 0.03), GREY,
                         translation_pose(*cube, TABLE_TOP + 0.03, cube_yaw), True),
               Primitive("can", "cylinder", (0.035, 0.035, 0.06), GREY, translation_pose(*can, TABLE_TOP + 0.06), True))
    disk = Primitive("target", "disk", (0.06, 0.06, 0.0), GREY, translation_pose(*target, TABLE_TOP + 0.001))
    return Scene("test", (6.0, 5.0, 2.8), GREY, (GREY,) * 4, GREY, (table, shelf, rug), objects, disk)


def staged(base: Scene, **hints) -> Scene:
    """``base`` with layout hints (work_surface_z, start_region, support_surfaces) set."""
    return replace(base, **hints)


def look_at(centre, target, roll: float = 0.0) -> np.ndarray:
    """(4, 4) camera-to-world, OpenCV axes (x right, y down, z forward), world z up."""
    c = np.asarray(centre, float)
    z = np.asarray(target, float) - c
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], 1) @ cv2.Rodrigues(np.array([0, 0, roll]))[0]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, c
    return T


def grasp_points(scene: Scene, T_wc: np.ndarray) -> np.ndarray:
    """(N, 3) world position of the grabber's grasp point."""
    return T_wc[:, :3, 3] + T_wc[:, :3, :3] @ np.asarray(scene.grabber.grasp_point)


def pitch_deg(T_wc: np.ndarray) -> np.ndarray:
    return np.degrees(np.arcsin(-T_wc[:, 2, 2]))  # optical axis below the horizon


def project(points: np.ndarray, T_wc: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """World points (N, 3) -> pixels (N, 2) by OpenCV, through world-to-camera inv(T_wc)."""
    T_cw = np.linalg.inv(T_wc)
    rvec, tvec = cv2.Rodrigues(T_cw[:3, :3])[0], T_cw[:3, 3]
    pts = np.asarray(points, float).reshape(-1, 1, 3)
    if intr.model == "fisheye":
        uv, _ = cv2.fisheye.projectPoints(pts, rvec, tvec, intr.K, np.asarray(intr.dist, float))
    else:
        uv, _ = cv2.projectPoints(pts, rvec, tvec, intr.K, np.asarray(intr.dist, float))
    return uv.reshape(-1, 2)


def find_black_square(rgb: np.ndarray, around: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Four sub-pixel corners and the (H, W) bool mask of the dark blob amid the points ``around``.

    The threshold is halfway between the black square and its white border, both
    measured in a window a little larger than ``around``.
    """
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    (u0, v0), (u1, v1) = around.min(axis=0), around.max(axis=0)
    pad = 0.3 * max(u1 - u0, v1 - v0)
    window = grey[max(0, int(v0 - pad)):int(v1 + pad) + 1, max(0, int(u0 - pad)):int(u1 + pad) + 1]
    lo, hi = np.percentile(window, 3), np.percentile(window, 97)
    _, labels = cv2.connectedComponents((grey < (lo + hi) / 2).astype(np.uint8))
    near = around.mean(axis=0)
    blob = (labels == labels[round(near[1]), round(near[0])]).astype(np.uint8)
    contour = max(cv2.findContours(blob, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)[0], key=cv2.contourArea)
    for eps in np.linspace(0.01, 0.1, 40):
        quad = cv2.approxPolyDP(contour, eps * cv2.arcLength(contour, True), True)
        if len(quad) == 4:
            break
    assert len(quad) == 4, "the dark blob is not a quadrilateral"
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    corners = cv2.cornerSubPix(grey, quad.reshape(-1, 1, 2).astype(np.float32), (4, 4), (-1, -1), crit)
    return corners.reshape(4, 2), blob.astype(bool)
