"""Ray-primitive intersection in a primitive's own frame, vectorised over a block of rays.

Every ``hit_*`` function takes the ray origin ``o`` (3,) in the primitive's frame and
the directions ``d = (dx, dy, dz)``, each an (h, w) float32 block of unit vectors,
and returns a :class:`Hit`. Misses give inf and NaN on purpose; callers silence
numpy's floating-point warnings (``np.errstate(all="ignore")``). Surface
coordinates ``(s, t)`` are metres in the primitive's frame *before* the per-face
shift of :func:`face_specs`; the shift makes them start at 0 on each face's tile.

Shapes and faces (codes index ``face_specs``):

* box (half extents hx, hy, hz): 6 faces, code ``2 * axis + (d_axis > 0)``, i.e.
  +x, -x, +y, -y, +z, -z; s, t along (y, z), (x, z), (x, y) for axes x, y, z.
* cylinder (r, r, h), axis z: 0 side (s = r * angle, t = z), 1 top, 2 bottom.
* sphere (r, r, r): one face, s = r * angle about z, t = z.
* disk (r, r, 0) and rect (hx, hy, 0): one flat face in the xy plane, two-sided.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

INF = np.float32(np.inf)


@dataclass
class Hit:
    t: np.ndarray  # (h, w) float32 ray distance, inf where missed
    code: np.ndarray | None  # (h, w) uint8 face code, None for one-face shapes
    s: np.ndarray | None  # (h, w) float32 surface coordinates, None when not asked for
    tt: np.ndarray | None
    ndl: np.ndarray | None  # (h, w) float32 normal . light, None when no light given


@dataclass(frozen=True)
class FaceSpec:
    """One face's texture tile: extent (metres), shift added to raw (s, t), and normal kind."""

    extent: tuple[float, float]
    shift: tuple[float, float]
    normal: tuple[float, float, float] | str  # fixed local normal, or "cylinder" / "sphere"


def face_specs(shape: str, half: tuple[float, float, float]) -> list[FaceSpec]:
    hx, hy, hz = half
    if shape == "box":
        st = {0: (hy, hz), 1: (hx, hz), 2: (hx, hy)}
        out = []
        for code in range(6):
            a, sign = code // 2, 1.0 - 2.0 * (code % 2)
            n = [0.0, 0.0, 0.0]
            n[a] = sign
            hs, ht = st[a]
            out.append(FaceSpec((2 * hs, 2 * ht), (hs, ht), tuple(n)))
        return out
    if shape == "cylinder":
        r = hx
        cap = FaceSpec((2 * r, 2 * r), (r, r), (0.0, 0.0, 1.0))
        return [FaceSpec((2 * np.pi * r, 2 * hz), (np.pi * r, hz), "cylinder"), cap,
                FaceSpec((2 * r, 2 * r), (r, r), (0.0, 0.0, -1.0))]
    if shape == "sphere":
        return [FaceSpec((2 * np.pi * hx, 2 * hx), (np.pi * hx, hx), "sphere")]
    return [FaceSpec((2 * hx, 2 * hy), (hx, hy), (0.0, 0.0, 1.0))]  # disk, rect


def texel_normals(spec: FaceSpec, half: tuple[float, float, float], s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Local normals (h, w, 3) at tile coordinates (s, t) (already shifted) of one face."""
    if not isinstance(spec.normal, str):
        return np.broadcast_to(np.asarray(spec.normal, np.float32), s.shape + (3,))
    r = half[0]
    phi = (s - spec.shift[0]) / r
    if spec.normal == "cylinder":
        return np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], axis=-1)
    z = np.clip((t - spec.shift[1]) / r, -1, 1)
    rho = np.sqrt(1 - z * z)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=-1)


def _inv(d: np.ndarray) -> np.ndarray:
    return np.float32(1.0) / d


def hit_box(o, d, half, light=None, coords=True) -> Hit:
    o = [float(v) for v in o]  # Python floats keep float32 arrays float32
    tmin, tmax = [], []
    for a in range(3):
        inv = _inv(d[a])
        t1, t2 = inv * np.float32(-half[a] - o[a]), inv * np.float32(half[a] - o[a])
        tmin.append(np.minimum(t1, t2))
        tmax.append(np.maximum(t1, t2))
    txy = np.maximum(tmin[0], tmin[1])
    t = np.maximum(txy, tmin[2])
    far = np.minimum(np.minimum(tmax[0], tmax[1]), tmax[2])
    np.copyto(t, INF, where=(t > far) | (t <= 0))
    is_z = tmin[2] >= txy
    is_y = (tmin[1] > tmin[0]) & ~is_z
    # Face code 2 * axis + (d_axis > 0): a ray going +axis meets the -axis face.
    code = (d[0] > 0).view(np.uint8)
    np.copyto(code, (d[1] > 0).view(np.uint8) + np.uint8(2), where=is_y)
    np.copyto(code, (d[2] > 0).view(np.uint8) + np.uint8(4), where=is_z)
    s = tt = ndl = None
    if coords:
        s = o[0] + t * d[0]
        py = o[1] + t * d[1]
        tt = o[2] + t * d[2]
        np.copyto(s, py, where=~(is_y | is_z))
        np.copyto(tt, py, where=is_z)
    if light is not None:
        ndl = np.array([light[0], -light[0], light[1], -light[1], light[2], -light[2]], np.float32).take(code)
    return Hit(t, code, s, tt, ndl)


def hit_cylinder(o, d, half, light=None, coords=True) -> Hit:
    o = [float(v) for v in o]  # Python floats keep float32 arrays float32
    r, h = half[0], half[2]
    dx, dy, dz = d
    a = dx * dx + dy * dy
    b = np.float32(o[0]) * dx + np.float32(o[1]) * dy
    c = np.float32(o[0] ** 2 + o[1] ** 2 - r * r)
    t = (-b - np.sqrt(b * b - a * c)) / a
    zs = np.float32(o[2]) + t * dz
    np.copyto(t, INF, where=~((np.abs(zs) <= h) & (t > 0)))
    code = np.zeros(t.shape, np.uint8)
    if abs(o[2]) > h:  # the camera sees at most one cap, the one on its side
        top = o[2] > 0
        tc = _inv(dz) * np.float32((h if top else -h) - o[2])
        cx, cy = o[0] + tc * dx, o[1] + tc * dy
        cap = (cx * cx + cy * cy <= r * r) & (tc > 0) & (tc < t)
        np.copyto(t, tc, where=cap)
        np.copyto(code, np.uint8(1 if top else 2), where=cap)
    else:
        cap = None
    s = tt = ndl = None
    if coords or light is not None:
        px, py = o[0] + t * dx, o[1] + t * dy
        pz = o[2] + t * dz
    if coords:
        s = np.arctan2(py, px) * np.float32(r)
        tt = pz
        if cap is not None:
            np.copyto(s, px, where=cap)
            np.copyto(tt, py, where=cap)
    if light is not None:
        ndl = (px * np.float32(light[0]) + py * np.float32(light[1])) * np.float32(1 / r)
        if cap is not None:
            np.copyto(ndl, np.float32(light[2] if o[2] > 0 else -light[2]), where=cap)
    return Hit(t, code, s, tt, ndl)


def hit_sphere(o, d, half, light=None, coords=True) -> Hit:
    o = [float(v) for v in o]  # Python floats keep float32 arrays float32
    r = half[0]
    b = np.float32(o[0]) * d[0] + np.float32(o[1]) * d[1] + np.float32(o[2]) * d[2]
    c = np.float32(o[0] ** 2 + o[1] ** 2 + o[2] ** 2 - r * r)
    t = -b - np.sqrt(b * b - c)
    np.copyto(t, INF, where=~(t > 0))
    s = tt = ndl = None
    if coords or light is not None:
        p = [o[k] + t * d[k] for k in range(3)]
    if coords:
        s, tt = np.arctan2(p[1], p[0]) * np.float32(r), p[2]
    if light is not None:
        ndl = (p[0] * np.float32(light[0]) + p[1] * np.float32(light[1]) + p[2] * np.float32(light[2])) / np.float32(r)
    return Hit(t, None, s, tt, ndl)


def _hit_plane(o, d, light, coords, inside) -> Hit:
    o = [float(v) for v in o]  # Python floats keep float32 arrays float32
    t = _inv(d[2]) * np.float32(-o[2])
    x, y = o[0] + t * d[0], o[1] + t * d[1]
    np.copyto(t, INF, where=~(inside(x, y) & (t > 0)))
    ndl = None
    if light is not None:
        # Two-sided: the face the camera sees is the lit one if the light is on its side.
        ndl = np.full(t.shape, np.float32(light[2] if o[2] >= 0 else -light[2]))
    return Hit(t, None, x if coords else None, y if coords else None, ndl)


def hit_disk(o, d, half, light=None, coords=True) -> Hit:
    r2 = np.float32(half[0] ** 2)
    return _hit_plane(o, d, light, coords, lambda x, y: x * x + y * y <= r2)


def hit_rect(o, d, half, light=None, coords=True) -> Hit:
    hx, hy = np.float32(half[0]), np.float32(half[1])
    return _hit_plane(o, d, light, coords, lambda x, y: (np.abs(x) <= hx) & (np.abs(y) <= hy))


RAYCASTERS = {"box": hit_box, "cylinder": hit_cylinder, "sphere": hit_sphere, "disk": hit_disk, "rect": hit_rect}
