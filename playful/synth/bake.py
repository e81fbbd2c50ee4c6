"""Bakes a Scene into what the renderer draws: one texture atlas and a list of solids.

Every surface gets a tile of the atlas (``textures.py``). Static surfaces carry
their Lambert shading (sun + ambient, times the environment tint) in the tile,
because their normals never change; movable objects and the grabber get unshaded
tiles and are shaded per pixel. Uniform surfaces that need no per-texel shading
get a single texel, and the renderer skips their surface coordinates.

The grabber's geometry in the camera frame (``grabber_parts``) lives here too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from playful.synth import textures
from playful.synth.raycast import face_specs, texel_normals
from playful.synth.rays import box_corners
from playful.synth.scene import Grabber, Marker, Material, Scene

MARKER_TEXELS = 32  # texels across a marker's black square; its edges fall on texel edges
DECAL_BIAS = 2e-3  # metres by which a flat decal (disk, marker) wins over the surface under it
GRABBER_COLOURS = {"pad": (0.38, 0.38, 0.4), "shaft": (0.62, 0.62, 0.64)}  # others: Grabber.colour


@dataclass
class Drawable:
    """One solid ready to intersect; ``faces`` rows are the atlas (x, y) of raw s = t = 0."""

    shape: str  # a raycast shape: box, cylinder, sphere, disk, rect
    half: tuple[float, float, float]
    faces: np.ndarray  # (F, 2) float32, indexed by face code
    density: float  # texels per metre; 0 for a uniform colour (no surface coordinates needed)
    radius: float  # bounding sphere about the pose origin
    corners: np.ndarray  # (8, 3) bounding box corners in the solid's frame
    pose: np.ndarray | None = None  # (4, 4) object-to-world; None: from FrameState or the grabber
    index: int = -1  # row of FrameState.object_poses when movable
    dynamic: bool = False  # shaded per pixel (movable objects, grabber) instead of baked
    bias: float = 0.0
    luts: tuple[np.ndarray, np.ndarray] = ()  # (256,) float32 atlas x, y per face code, for cv2.LUT

    def finish(self, corner: np.ndarray) -> None:
        """Turns ``faces`` from per-face shifts into atlas positions, given the tiles' (F, 2) corners."""
        self.faces = corner + self.faces
        codes = np.minimum(np.arange(256), len(self.faces) - 1)
        self.luts = (self.faces[codes, 0].copy(), self.faces[codes, 1].copy())


@dataclass
class Baked:
    """The atlas and everything that samples it."""

    atlas: np.ndarray  # (Ha, Wa, 4) uint8, display-encoded
    room_origin: tuple[float, float]  # atlas (x, y) of wall 0's s = t = 0 (face k: + k * room_stride in x)
    room_stride: float  # atlas columns from one room face's tile to the next
    density: float  # texels per metre of the room faces
    drawables: list[Drawable]  # static solids first, then movable objects
    grabber: dict[str, Drawable]  # by part name of grabber_parts


def bake(scene: Scene, density: float) -> Baked:
    """Bakes ``scene`` with about ``density`` texels per metre (small solids get more)."""
    lit = _Lighting(scene)
    atlas = textures.AtlasBuilder()
    room_id, stride = atlas.add(_room_strip(scene, density, lit)), _room_stride(scene, density)
    statics = list(scene.furniture) + ([scene.target] if scene.target is not None else [])
    todo = [_primitive(p.shape, p.size, p.material, p.pose_matrix, density, lit, atlas) for p in statics]
    todo += [_primitive(p.shape, p.size, p.material, None, density, lit, atlas, index=k)
             for k, p in enumerate(scene.objects)]
    todo += [_marker(m, lit, atlas) for m in scene.markers]
    grabber = {}
    for name, shape, half, _ in grabber_parts(scene.grabber, 1.0):
        colour = GRABBER_COLOURS.get(name, scene.grabber.colour)
        grabber[name] = _primitive(shape, half, Material(colour), None, density, lit, atlas)
    image, tiles = atlas.build()
    corner = np.array([[t.ox, t.oy] for t in tiles], np.float32)  # (N, 2) atlas (x, y) of s = t = 0
    for d, ids in todo + list(grabber.values()):
        d.finish(corner[ids])
    origin = (float(corner[room_id, 0]) + textures.PAD, float(corner[room_id, 1]))
    return Baked(image, origin, stride, density, [d for d, _ in todo], {k: d for k, (d, _) in grabber.items()})


class _Lighting:
    """Linear Lambert factors for world normals, and the tint every albedo is multiplied by."""

    def __init__(self, scene: Scene):
        light = -np.asarray(scene.lighting.direction, dtype=np.float64)
        self.towards = light / np.linalg.norm(light)
        self.ambient, self.diffuse = scene.lighting.ambient, scene.lighting.diffuse
        self.tint = np.asarray(scene.lighting.tint, dtype=np.float32)

    def shade(self, n_world: np.ndarray) -> np.ndarray:
        """(..., 3) normals -> (..., 1) float32 factors."""
        return (self.ambient + self.diffuse * np.maximum(0.0, n_world @ self.towards)).astype(np.float32)[..., None]


_ROOM_NORMALS = [(0, 1, 0), (-1, 0, 0), (0, -1, 0), (1, 0, 0), (0, 0, 1), (0, 0, -1)]  # inwards


def _room_stride(scene: Scene, density: float) -> int:
    W, D, _ = scene.room
    return int(np.ceil(max(W, D) * density)) + 2 * textures.PAD


def _room_strip(scene: Scene, density: float, lit: _Lighting) -> np.ndarray:
    """Walls y=0, x=W, y=D, x=0, floor, ceiling side by side, one per ``_room_stride`` columns.

    Walls use s = the horizontal world coordinate (x or y) and t = z; floor and
    ceiling use (x, y). Equal strides let the renderer find a face's tile by
    arithmetic on the face code instead of a table lookup.
    """
    W, D, H = scene.room
    extents = [(W, H), (D, H), (W, H), (D, H), (W, D), (W, D)]
    mats = list(scene.walls) + [scene.floor, scene.ceiling]
    stride, pad = _room_stride(scene, density), textures.PAD
    rows = int(np.ceil(max(H, D) * density))
    strip = np.zeros((rows, stride * 6, 3), np.float32)
    patterns: dict = {}  # opposite walls of one material share their pattern
    for k, ((es, et), n, m) in enumerate(zip(extents, _ROOM_NORMALS, mats)):
        if (m, es, et) not in patterns:
            patterns[m, es, et] = textures.evaluate(m, *textures.tile_grid(es, et, density))
        tile = patterns[m, es, et] * lit.tint * lit.shade(np.asarray(n, float))
        # Edge-replicate each face out to its slot, so bilinear lookups never see a neighbour.
        h, w = tile.shape[:2]
        strip[:, k * stride:(k + 1) * stride] = np.pad(tile, ((0, rows - h), (pad, stride - pad - w), (0, 0)),
                                                       mode="edge")
    return strip


def _primitive(shape, size, material, pose, density, lit, atlas, index: int = -1):
    """Bakes one solid's faces; returns (Drawable with faces = shifts in texels, tile ids).

    ``pose`` None means the solid moves (an object, or the grabber): it is shaded per pixel.
    """
    dynamic = pose is None
    half = tuple(float(v) for v in size)
    specs = face_specs(shape, half)
    flat = all(not isinstance(f.normal, str) for f in specs)
    uniform = material.pattern == "plain" and (dynamic or flat)
    largest = max(max(f.extent) for f in specs)
    density = 0.0 if uniform else min(density * (3.0 if largest < 0.4 else 1.0), 1024 / max(largest, 1e-6))
    ids, shifts = [], []
    for spec in specs:
        if uniform:
            s = t = np.zeros((1, 1), np.float32)
        else:
            s, t = textures.tile_grid(spec.extent[0], spec.extent[1], density)
        colour = textures.evaluate(material, s, t) * lit.tint
        if not dynamic:
            colour = colour * lit.shade(texel_normals(spec, half, s, t) @ pose[:3, :3].T)
        ids.append(atlas.add(colour))
        # Uniform: the single texel's centre; else raw (s, t) = 0 sits shift * density texels in.
        shifts.append((0.5, 0.5) if uniform else (spec.shift[0] * density, spec.shift[1] * density))
    if shape in ("box", "rect"):
        radius = float(np.linalg.norm(half))
    else:
        radius = float(np.hypot(half[0], half[2])) if shape == "cylinder" else half[0]
    extent = (half[0], half[1], half[2]) if shape != "sphere" else (half[0],) * 3
    d = Drawable(shape, half, np.asarray(shifts, np.float32), density, radius * 1.001 + 1e-4,
                 box_corners(extent) * 1.001, pose=pose, index=index, dynamic=dynamic,
                 bias=DECAL_BIAS if shape in ("disk", "rect") else 0.0)
    return d, ids


def _marker(m: Marker, lit: _Lighting, atlas: textures.AtlasBuilder) -> tuple[Drawable, list[int]]:
    """A black square in a white border; the square's edges fall exactly on texel edges."""
    pose, side = marker_pose(m)
    n, b = MARKER_TEXELS, max(1, round(m.border * MARKER_TEXELS))
    density = n / side
    j = np.arange(n + 2 * b)
    inside = (j >= b) & (j < b + n)
    black = (inside[:, None] & inside[None, :])[..., None]
    colour = np.where(black, np.float32(0.03), np.float32(0.92)) * lit.tint * lit.shade(pose[:3, 2])
    half = (0.5 * side * (n + 2 * b) / n,) * 2 + (0.0,)
    d = Drawable("rect", half, np.array([[half[0] * density, half[1] * density]], np.float32), density,
                 float(np.hypot(half[0], half[1])) * 1.001, box_corners(half) * 1.001, pose=pose, bias=DECAL_BIAS)
    return d, [atlas.add(colour)]


def marker_pose(m: Marker) -> tuple[np.ndarray, float]:
    """(4, 4) pose of a marker's square (centre; x along corner 0->1, y along 0->3, z front) and side."""
    c = np.asarray(m.corners, dtype=np.float64)
    if c.shape != (4, 3):
        raise ValueError(f"marker {m.name!r} needs 4 corners of 3 coordinates, got shape {c.shape}")
    e1, e2 = c[1] - c[0], c[3] - c[0]
    side = float(np.linalg.norm(e1))
    tol = 1e-6 * max(side, 1.0)
    if abs(np.linalg.norm(e2) - side) > tol or abs(e1 @ e2) > tol * side or np.linalg.norm(c[2] - c[1] - e2) > tol:
        raise ValueError(f"marker {m.name!r}: corners must form a square, got {c.tolist()}")
    x, y = e1 / side, e2 / side
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, np.cross(x, y), c.mean(axis=0)
    return T, side


def grabber_parts(g: Grabber, opening: float) -> list[tuple[str, str, tuple[float, float, float], np.ndarray]]:
    """The grabber's solids in the camera frame: (part, shape, half size, (4, 4) part-to-camera).

    Two fingers run from a hinge behind and below ``grasp_point`` to tips on either
    side of it; ``opening`` (0..1) swings the tips apart until the rubber pads on
    their inner faces are ``max_gap`` apart (they touch at 0).
    """
    opening = float(np.clip(opening, 0.0, 1.0))
    tip = np.asarray(g.grasp_point, dtype=np.float64)
    back = np.array([0.0, 0.3, -1.0]) / np.hypot(0.3, 1.0)  # from the tips towards the hand
    hinge = tip + back * g.finger_length
    pad, thick, half_w = 0.004, 0.006, g.finger_width / 2
    parts = []
    for side in (-1.0, 1.0):
        x = np.array([side, 0.0, 0.0])
        t_i = tip + x * (opening * g.max_gap / 2 + 2 * pad + half_w)
        b_i = hinge + x * (0.004 + half_w)
        frame = _frame(t_i, b_i)
        parts.append(("finger", "box", (half_w, thick, float(np.linalg.norm(t_i - b_i)) / 2), frame))
        pad_pose = frame.copy()
        pad_pose[:3, 3] = t_i - frame[:3, 2] * 0.03 - side * frame[:3, 0] * (half_w + pad)
        parts.append(("pad", "box", (pad, thick + 0.002, 0.03), pad_pose))
    parts.append(("housing", "box", (half_w * 2 + 0.012, 0.016, 0.03), _frame(hinge, hinge + back)))
    parts.append(("shaft", "cylinder", (0.011, 0.011, 0.29), _frame(hinge + back * 0.02, hinge + back * 0.6)))
    return parts


def _frame(tip: np.ndarray, base: np.ndarray) -> np.ndarray:
    """(4, 4) pose centred between base and tip: local z along base->tip, local x near camera x."""
    z = (tip - base) / np.linalg.norm(tip - base)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    x /= np.linalg.norm(x)
    y = (z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0])  # z cross x
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, (tip + base) / 2
    return T
