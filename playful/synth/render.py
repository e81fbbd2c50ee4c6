"""Ray-cast renderer of a :class:`Scene`: pure numpy/OpenCV, deterministic, fast on one core.

How a frame is made (``Renderer.render``):

1. Per-pixel camera-frame rays are built once (``rays.py``), so the pixels obey
   exactly the camera model ``cv2.projectPoints`` / ``cv2.fisheye`` uses.
2. The room box is hit analytically by every ray. Each solid (furniture, objects,
   target, markers, grabber parts) is intersected (``raycast.py``) only inside
   the screen rectangle it can cover, and kept where it is nearer (a depth buffer).
3. Every surface is baked once into a texture atlas (``bake.py``); a pixel stores
   atlas coordinates and one ``cv2.remap`` fetches all colours. Movable objects
   and the grabber are then shaded per pixel from a lookup table of n.l.

Nothing here uses threads; numbers are float32 and every step is deterministic,
so the same inputs give identical pixels.

Usage::

    renderer = Renderer(scene, Intrinsics.from_fov(320, 240, 90))
    rgb = renderer.render(FrameState(T_wc, scene.initial_object_poses(), gripper=0.5))
"""

from __future__ import annotations

import cv2
import numpy as np

from playful.synth import textures
from playful.synth.bake import Drawable, bake, grabber_parts
from playful.synth.raycast import RAYCASTERS
from playful.synth.rays import ScreenCuller, camera_rays
from playful.synth.scene import FrameState, Intrinsics, Scene

__all__ = ["Renderer", "camera_rays"]

LUT_SIZE = 1024
LUT_RANGE = 1.02  # n.l beyond +-1 by rounding still lands in the table


class Renderer:
    """Renders one Scene through one camera for any FrameState (see the module docstring).

    ``texel_density`` (texels per metre of surface) defaults to focal length / 1.6,
    so that textures are about as sharp as the pixels 1.6 m away.
    """

    def __init__(self, scene: Scene, intrinsics: Intrinsics, texel_density: float | None = None):
        self.scene, self.intrinsics = scene, intrinsics
        rays, self._valid = camera_rays(intrinsics)  # (H, W, 3) float32, (H, W) bool
        self._rays = np.ascontiguousarray(rays.transpose(2, 0, 1))  # (3, H, W): one plane per axis
        self._all_valid = bool(self._valid.all())
        self._culler = ScreenCuller(rays, intrinsics)
        density = texel_density or float(np.clip(max(intrinsics.fx, intrinsics.fy) / 1.6, 40, 160))
        self._baked = bake(scene, density)
        light = -np.asarray(scene.lighting.direction, dtype=np.float64)
        self._light = light / np.linalg.norm(light)  # world, towards the light
        x = np.linspace(-LUT_RANGE, LUT_RANGE, LUT_SIZE)
        lit = scene.lighting.ambient + scene.lighting.diffuse * np.maximum(0.0, x)
        self._lut = (lit ** (1 / textures.GAMMA)).astype(np.float32)  # display-encoded shading factor
        h, w = intrinsics.height, intrinsics.width
        self._t, self._mx, self._my = (np.empty((h, w), np.float32) for _ in range(3))
        self._shade = np.ones((h, w), np.float32)
        x0, stride = self._baked.room_origin[0], self._baked.room_stride
        self._room_lut = (x0 + stride * np.minimum(np.arange(256), 5)).astype(np.float32)  # face code -> atlas x
        self._grip: tuple[float, list] | None = None  # the grabber's parts for the last opening seen
        self._statics = [d for d in self._baked.drawables if d.index < 0]
        self._movables = [d for d in self._baked.drawables if d.index >= 0]
        self._static_centres = np.array([d.pose[:3, 3] for d in self._statics]).reshape(-1, 3)
        self._static_corners = np.array([d.corners @ d.pose[:3, :3].T + d.pose[:3, 3]
                                         for d in self._statics]).reshape(-1, 8, 3)

    def render(self, state: FrameState) -> np.ndarray:
        """(H, W, 3) uint8 RGB image of the scene seen from ``state.T_wc``."""
        T = np.asarray(state.T_wc, dtype=np.float64)
        R, o = T[:3, :3], T[:3, 3]
        dirty = None  # union of the rectangles where per-pixel shading was written
        with np.errstate(all="ignore"):  # rays that miss make inf and NaN; they are never kept
            self._draw_room(R, o)
            for d, pose, camera, rect in self._visible(state, R, o):
                if self._draw(d, pose, camera, R, o, rect) and d.dynamic:
                    dirty = rect if dirty is None else (min(dirty[0], rect[0]), max(dirty[1], rect[1]),
                                                        min(dirty[2], rect[2]), max(dirty[3], rect[3]))
        img = cv2.remap(self._baked.atlas, self._mx, self._my, cv2.INTER_LINEAR)  # (H, W, 4) uint8
        if dirty is not None:
            r0, r1, c0, c1 = dirty
            s = self._shade[r0:r1, c0:c1]
            img[r0:r1, c0:c1] = cv2.multiply(img[r0:r1, c0:c1], cv2.merge([s, s, s, s]), dtype=cv2.CV_8U)
            s.fill(1.0)
        rgb = cv2.cvtColor(img, cv2.COLOR_RGBA2RGB)
        if not self._all_valid:
            rgb[~self._valid] = 0
        return rgb

    def _visible(self, state: FrameState, R: np.ndarray, o: np.ndarray) -> list:
        """(drawable, pose, pose is camera-relative, rectangle) for every solid that may be seen.

        Movable objects and the grabber come last, so that the static surfaces drawn
        before them never have to reset the per-pixel shading buffer.
        """
        poses = np.asarray(state.object_poses, dtype=np.float64).reshape(-1, 4, 4)
        if len(poses) != len(self.scene.objects):
            raise ValueError(f"FrameState has {len(poses)} object poses; the scene has {len(self.scene.objects)}")
        jobs = [(d, d.pose, False) for d in self._statics] + [(d, poses[d.index], False) for d in self._movables]
        centres = [self._static_centres] + [poses[d.index][None, :3, 3] for d in self._movables]
        corners = [self._static_corners] + [(d.corners @ poses[d.index][:3, :3].T + poses[d.index][:3, 3])[None]
                                            for d in self._movables]
        centres = (np.concatenate(centres) - o) @ R  # world -> camera frame: R^T (p - o), row-wise
        corners = (np.concatenate(corners) - o) @ R
        if self._grip is None or self._grip[0] != state.gripper:
            parts = grabber_parts(self.scene.grabber, state.gripper)
            self._grip = (state.gripper, [(self._baked.grabber[name], pose) for name, _, _, pose in parts])
        grabber = self._grip[1]
        jobs += [(d, pose, True) for d, pose in grabber]
        centres = np.concatenate([centres, np.array([pose[:3, 3] for _, pose in grabber])])
        corners = np.concatenate([corners, np.array([d.corners @ p[:3, :3].T + p[:3, 3] for d, p in grabber])])
        radii = np.array([d.radius for d, _, _ in jobs])
        rects = self._culler.rects(centres, radii, corners)
        return [job + (rect,) for job, rect in zip(jobs, rects) if rect is not None]

    def _draw_room(self, R: np.ndarray, o: np.ndarray) -> None:
        """Fills the depth and atlas-coordinate buffers with the room box, for every pixel."""
        W, D, H = self.scene.room
        h, w = self._t.shape
        dx, dy, dz = (R.astype(np.float32) @ self._rays.reshape(3, -1)).reshape(3, h, w)  # world rays
        ix, iy, iz = 1 / dx, 1 / dy, 1 / dz
        tx = np.maximum(ix * np.float32(-o[0]), ix * np.float32(W - o[0]))
        ty = np.maximum(iy * np.float32(-o[1]), iy * np.float32(D - o[1]))
        tz = np.maximum(iz * np.float32(-o[2]), iz * np.float32(H - o[2]))
        tyz = np.minimum(ty, tz)
        t = np.minimum(tx, tyz, out=self._t)
        is_x = tx <= tyz
        is_z = (tz <= ty) & ~is_x
        # Surface coordinates: walls (horizontal world coordinate, z); floor and ceiling (x, y).
        ox, oy, oz = (float(v) for v in o)
        s = ox + t * dx
        py = oy + t * dy
        tt = oz + t * dz
        np.copyto(s, py, where=is_x)
        np.copyto(tt, py, where=is_z)
        # Face code in Scene.walls order, then floor, ceiling: y=0, x=W, y=D, x=0, z=0, z=H.
        code = (dy > 0).view(np.uint8) * np.uint8(2)
        np.copyto(code, np.uint8(3) - (dx > 0).view(np.uint8) * np.uint8(2), where=is_x)
        np.copyto(code, np.uint8(4) + (dz > 0).view(np.uint8), where=is_z)
        dens = np.float32(self._baked.density)
        cv2.LUT(code, self._room_lut, dst=self._mx)
        self._mx += s * dens
        np.multiply(tt, dens, out=self._my)
        self._my += np.float32(self._baked.room_origin[1])

    def _draw(self, d: Drawable, pose: np.ndarray, camera: bool, R, o, rect) -> bool:
        """Intersects one solid inside ``rect`` and keeps its nearer pixels; True if any."""
        r0, r1, c0, c1 = rect
        Rp = pose[:3, :3]
        if camera:  # pose is part-to-camera; rays are already in the camera frame
            M, origin, light = Rp.T, -(Rp.T @ pose[:3, 3]), Rp.T @ (R.T @ self._light)
        else:
            M, origin, light = Rp.T @ R, Rp.T @ (o - pose[:3, 3]), Rp.T @ self._light
        block = np.ascontiguousarray(self._rays[:, r0:r1, c0:c1])
        rays = (M.astype(np.float32) @ block.reshape(3, -1)).reshape(block.shape)  # (3, h, w) local rays
        hit = RAYCASTERS[d.shape](origin, rays, d.half, light if d.dynamic else None, d.density > 0)
        t = hit.t - np.float32(d.bias) if d.bias else hit.t
        depth = self._t[r0:r1, c0:c1]
        win = t < depth
        if not win.any():
            return False
        np.copyto(depth, t, where=win)
        if hit.code is None:
            fx, fy = d.faces[0, 0], d.faces[0, 1]
        else:
            fx, fy = cv2.LUT(hit.code, d.luts[0]), cv2.LUT(hit.code, d.luts[1])
        if d.density > 0:
            dens = np.float32(d.density)
            fx, fy = fx + hit.s * dens, fy + hit.tt * dens
        np.copyto(self._mx[r0:r1, c0:c1], fx, where=win)
        np.copyto(self._my[r0:r1, c0:c1], fy, where=win)
        if d.dynamic:  # n.l is NaN off the solid; those pixels are not kept
            idx = ((hit.ndl + np.float32(LUT_RANGE)) * np.float32((LUT_SIZE - 1) / (2 * LUT_RANGE))
                   + np.float32(0.5)).astype(np.int32)
            np.copyto(self._shade[r0:r1, c0:c1], self._lut.take(idx, mode="clip"), where=win)
        return True
