"""Placing things in a room: furniture along walls and in the open, markers, objects, task areas.

Everything is placed with axis-aligned footprints (pieces turn by quarter turns
only), checked against what is already there, so pieces never overlap and a
walkway stays free. Walls are numbered as ``Scene.walls``: y=0, x=W, y=D, x=0;
wall k runs counter-clockwise seen from above, and a piece against it turns by
k quarter turns (its front, piece +y, faces into the room).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from playful.synth.furniture import Piece
from playful.synth.scene import Marker, Material, Primitive, as_pose_tuple, translation_pose

WALL_GAP = 0.01  # m between a wall piece and its wall
MARKER_OFFSET = 0.003  # m markers stand in front of their wall, so they never tie with it


@dataclass
class Layout:
    room: tuple[float, float, float]
    furniture: list[Primitive] = field(default_factory=list)
    surfaces: list[tuple[float, float, float, float, float]] = field(default_factory=list)  # x0 y0 x1 y1 z
    blocked: list[tuple[float, float, float, float]] = field(default_factory=list)  # footprints (+ reserved)
    pieces: list[tuple[tuple[float, float, float, float], float]] = field(default_factory=list)  # box, top
    hung: list[list[tuple[float, float]]] = field(default_factory=lambda: [[], [], [], []])  # spans along walls

    def wall(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(origin, along, inward normal, length) of wall k, in xy."""
        W, D, _ = self.room
        origin, along, normal, length = [((0, 0), (1, 0), (0, 1), W), ((W, 0), (0, 1), (-1, 0), D),
                                         ((W, D), (-1, 0), (0, -1), W), ((0, D), (0, -1), (1, 0), D)][k]
        return np.asarray(origin, float), np.asarray(along, float), np.asarray(normal, float), float(length)

    def free(self, box: tuple[float, float, float, float], clearance: float = 0.0) -> bool:
        """Whether an xy box lies inside the room and clear of everything placed (grown by clearance)."""
        W, D, _ = self.room
        x0, y0, x1, y1 = box
        if x0 < -1e-9 or y0 < -1e-9 or x1 > W + 1e-9 or y1 > D + 1e-9:
            return False
        return all(x1 + clearance <= b[0] or x0 - clearance >= b[2] or y1 + clearance <= b[1]
                   or y0 - clearance >= b[3] for b in self.blocked)

    def place(self, piece: Piece, centre, quarter: int, clearance: float = 0.0) -> bool:
        """Adds the piece turned by ``quarter`` quarter turns at xy ``centre`` if it fits; True if it did."""
        hx, hy = piece.half if quarter % 2 == 0 else piece.half[::-1]
        cx, cy = float(centre[0]), float(centre[1])
        box = (cx - hx, cy - hy, cx + hx, cy + hy)
        if not self.free(box, clearance):
            return False
        yaw = quarter * np.pi / 2
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        for name, shape, size, material, local in piece.parts:
            pose = np.eye(4)
            pose[:3, :3] = rot
            pose[:3, 3] = (cx, cy, 0.0) + rot @ np.asarray(local, float)
            self.furniture.append(Primitive(name, shape, tuple(float(v) for v in size), material, as_pose_tuple(pose)))
        for x0, y0, x1, y1, z in piece.surfaces:
            corners = rot[:2, :2] @ np.array([[x0, x1], [y0, y1]])
            self.surfaces.append((cx + corners[0].min(), cy + corners[1].min(), cx + corners[0].max(),
                                  cy + corners[1].max(), float(z)))
        self.blocked.append(box)
        self.pieces.append((box, piece.height))
        return True

    def wall_clear(self, k: int, a0: float, a1: float, z: float, depth: float = 0.9) -> bool:
        """Whether wall k is free over [a0, a1] above height z: nothing hung there, nothing taller in front."""
        if any(b0 < a1 and b1 > a0 for b0, b1 in self.hung[k]):
            return False
        origin, along, normal, _ = self.wall(k)
        ends = np.array([origin + along * a0, origin + along * a1 + normal * depth])
        x0, y0, x1, y1 = (*ends.min(0), *ends.max(0))
        return not any(top > z and box[0] < x1 and box[2] > x0 and box[1] < y1 and box[3] > y0
                       for box, top in self.pieces)

    def place_on_wall(self, piece: Piece, k: int, rng: np.random.Generator, tries: int = 12) -> bool:
        origin, along, normal, length = self.wall(k)
        if 2 * piece.half[0] > length - 0.1:
            return False
        for _ in range(tries):
            a = rng.uniform(piece.half[0] + 0.02, length - piece.half[0] - 0.02)
            centre = origin + along * a + normal * (piece.half[1] + WALL_GAP)
            if self.place(piece, centre, k, clearance=0.02):
                return True
        return False

    def place_free(self, piece: Piece, rng: np.random.Generator, margin: float = 0.6, tries: int = 20) -> bool:
        """Somewhere in the open, ``margin`` from walls and other pieces (a walkway)."""
        W, D, _ = self.room
        for _ in range(tries):
            quarter = int(rng.integers(4))
            hx, hy = piece.half if quarter % 2 == 0 else piece.half[::-1]
            if W - 2 * (hx + margin) <= 0 or D - 2 * (hy + margin) <= 0:
                return False
            centre = rng.uniform((hx + margin, hy + margin), (W - hx - margin, D - hy - margin))
            if self.place(piece, centre, quarter, clearance=margin):
                return True
        return False

    def reserve(self, box: tuple[float, float, float, float]) -> None:
        """Keeps an xy box free of furniture placed later (walkways, task areas)."""
        W, D, _ = self.room
        self.blocked.append((max(0.0, box[0]), max(0.0, box[1]), min(W, box[2]), min(D, box[3])))


def wall_markers(layout: Layout, rng: np.random.Generator, count: int) -> list[Marker]:
    """Up to ``count`` markers on free wall spans (above low furniture), at least one per chosen wall."""
    markers, walls = [], list(rng.permutation(4))
    for i in range(count * 6):
        k = int(walls[i % 4])
        origin, along, normal, length = layout.wall(k)
        side = rng.uniform(0.16, 0.26)
        span = side * 1.5 + 0.1  # marker with its white border, plus a gap
        a = rng.uniform(span / 2 + 0.1, length - span / 2 - 0.1) if length > span + 0.2 else None
        if a is None:
            continue
        zc = rng.uniform(1.15, min(1.9, layout.room[2] - 0.4))
        if not layout.wall_clear(k, a - span / 2, a + span / 2, zc - span / 2 - 0.05):
            continue
        layout.hung[k].append((a - span / 2, a + span / 2))
        p = np.array([*(origin + along * a + normal * MARKER_OFFSET), zc])
        right, up = -np.array([*along, 0.0]), np.array([0.0, 0.0, 1.0])
        h = side / 2
        corners = [p - right * h - up * h, p + right * h - up * h, p + right * h + up * h, p - right * h + up * h]
        markers.append(Marker(f"marker{len(markers)}", tuple(tuple(float(v) for v in c) for c in corners)))
        if len(markers) == count:
            break
    return markers


def wall_pictures(layout: Layout, rng: np.random.Generator, materials: list[Material], count: int) -> None:
    """Flat panels (pictures, boards, posters) hung on free wall spans."""
    for _ in range(count * 4):
        if count <= 0 or not materials:
            return
        k = int(rng.integers(4))
        origin, along, normal, length = layout.wall(k)
        w, h = rng.uniform(0.4, 1.2), rng.uniform(0.4, 0.9)
        if length < w + 0.6:
            continue
        a, zc = rng.uniform(w / 2 + 0.3, length - w / 2 - 0.3), rng.uniform(1.3, min(1.8, layout.room[2] - h / 2 - 0.2))
        if not layout.wall_clear(k, a - w / 2 - 0.05, a + w / 2 + 0.05, zc - h / 2 - 0.05, depth=0.3):
            continue
        layout.hung[k].append((a - w / 2 - 0.05, a + w / 2 + 0.05))
        yaw = k * np.pi / 2
        c, s = np.cos(yaw), np.sin(yaw)
        pose = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, zc], [0, 0, 0, 1.0]])
        pose[:2, 3] = origin + along * a + normal * 0.012
        material = materials[int(rng.integers(len(materials)))]
        layout.furniture.append(Primitive(f"picture{k}-{len(layout.furniture)}", "box", (w / 2, 0.01, h / 2),
                                          material, as_pose_tuple(pose)))
        count -= 1


def footprint_radius(obj: Primitive) -> float:
    return float(np.hypot(obj.size[0], obj.size[1])) if obj.shape == "box" else float(obj.size[0])


def rest_on(obj: Primitive, x: float, y: float, z: float, yaw: float) -> Primitive:
    """``obj`` standing on a surface at height z, centred at (x, y), turned by yaw about z."""
    half_h = obj.size[0] if obj.shape == "sphere" else obj.size[2]
    return obj.with_pose(translation_pose(x, y, z + half_h, yaw))


def scatter(layout: Layout, objects: list[Primitive], rng: np.random.Generator,
            floor_share: float = 0.3) -> list[Primitive]:
    """Puts each object on a furniture top (up to 1.6 m) or the open floor, apart from the others."""
    W, D, _ = layout.room
    tops = [s for s in layout.surfaces if s[4] <= 1.6]
    placed: list[Primitive] = []
    for obj in objects:
        r = footprint_radius(obj)
        for _ in range(40):
            if tops and rng.random() > floor_share:
                x0, y0, x1, y1, z = tops[int(rng.integers(len(tops)))]
                if x1 - x0 < 2 * r + 0.02 or y1 - y0 < 2 * r + 0.02:
                    continue
                x, y = rng.uniform(x0 + r + 0.01, x1 - r - 0.01), rng.uniform(y0 + r + 0.01, y1 - r - 0.01)
            else:
                x, y, z = rng.uniform(0.5, W - 0.5), rng.uniform(0.5, D - 0.5), 0.0
                if not layout.free((x - r, y - r, x + r, y + r), 0.25):
                    continue
            if all(np.hypot(x - p.position[0], y - p.position[1]) > r + footprint_radius(p) + 0.04 or
                   abs(z - (p.position[2] - (p.size[0] if p.shape == "sphere" else p.size[2]))) > 0.05
                   for p in placed):
                placed.append(rest_on(obj, x, y, z, rng.uniform(-np.pi, np.pi)))
                break
    return placed


@dataclass(frozen=True)
class TaskArea:
    """Where a push or stack demonstration happens (world xy, metres)."""

    surface_z: float
    region: tuple[float, float, float, float]  # usable top of the work surface
    first: np.ndarray  # (2,) objects[0]
    second: np.ndarray  # (2,) the target (push) or objects[1] (stack)
    start: tuple[float, float, float, float]  # where the camera may start, clear of furniture


def task_on_table(layout: Layout, piece: Piece, rng: np.random.Generator, gap: tuple[float, float],
                  keep: float) -> TaskArea | None:
    """Places ``piece`` (a table) with room to stand on its -y side; objects go across it, +y-wards.

    ``gap`` is the range of distances between the two task points; each stays
    ``keep`` inside the top's edge.
    """
    W, D, _ = layout.room
    x0, y0, x1, y1, z = piece.surfaces[0]
    for _ in range(30):
        quarter = int(rng.integers(4))
        yaw = quarter * np.pi / 2
        rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        hx, hy = piece.half if quarter % 2 == 0 else piece.half[::-1]
        person = rot @ [0.0, -1.0]  # unit vector from the table towards where the person stands
        stand = 1.4  # m of open floor on the person's side
        lo = np.array([hx, hy]) + 0.45 + np.maximum(0, -person) * stand
        hi = np.array([W, D]) - np.array([hx, hy]) - 0.45 - np.maximum(0, person) * stand
        local = _pair_on_top((x0, y0, x1, y1), rng, gap, keep)
        if np.any(hi <= lo) or local is None:
            continue
        centre = rng.uniform(lo, hi)
        first, second = (centre + rot @ p for p in local)
        start = _start_box(first, second, 1.15)
        if not (layout.free(_grow(start, 0.3)) and layout.place(piece, centre, quarter, clearance=0.3)):
            continue
        table = layout.blocked[-1]
        layout.reserve((min(table[0], start[0]) - 0.5, min(table[1], start[1]) - 0.5,
                        max(table[2], start[2]) + 0.5, max(table[3], start[3]) + 0.5))
        corners = np.array([centre + rot @ p for p in [(x0, y0), (x1, y1)]])
        return TaskArea(z, (*corners.min(0), *corners.max(0)), first, second, start)
    return None


def _pair_on_top(top, rng, gap, keep, reach: float = 0.75) -> tuple[np.ndarray, np.ndarray] | None:
    """Two points on a top: the first near its -y edge, the second ``gap`` away, roughly +y-wards,
    at most ``reach`` from that edge (a person standing there can still get to it)."""
    x0, y0, x1, y1 = top
    for _ in range(100):
        first = np.array([rng.uniform(x0 + keep, x1 - keep), y0 + keep + rng.uniform(0.0, 0.06)])
        angle = rng.uniform(-0.6, 0.6)
        second = first + rng.uniform(*gap) * np.array([np.sin(angle), np.cos(angle)])
        if x0 + keep <= second[0] <= x1 - keep and y0 + keep <= second[1] <= min(y1 - keep, y0 + reach):
            return first, second
    return None


def task_on_floor(layout: Layout, rng: np.random.Generator, gap: tuple[float, float]) -> TaskArea | None:
    """An open floor patch with room to stand behind the first point; reserved before furniture."""
    W, D, _ = layout.room
    for _ in range(100):
        yaw = rng.uniform(-np.pi, np.pi)
        u = np.array([np.cos(yaw), np.sin(yaw)])
        first = rng.uniform((0.8, 0.8), (W - 0.8, D - 0.8))
        second = first + rng.uniform(*gap) * u
        pts = np.array([first - 1.4 * u, second + 0.3 * u])
        span = (*pts.min(0), *pts.max(0))
        zone = _clip(_grow(span, 0.6), W, D)
        start = _start_box(first, second, 1.15)
        if not (layout.free(_grow(start, 0.3)) and layout.free(_grow(span, 0.3)) and layout.free(zone)):
            continue
        layout.reserve(zone)
        region = (*(np.minimum(first, second) - 0.3), *(np.maximum(first, second) + 0.3))
        return TaskArea(0.0, region, first, second, start)
    return None


def _start_box(first, second, distance: float) -> tuple[float, float, float, float]:
    """A 0.5 m square on the floor ``distance`` behind ``first``, seen from ``second``."""
    u = (second - first) / max(np.linalg.norm(second - first), 1e-9)
    c = first - distance * u
    return (float(c[0] - 0.25), float(c[1] - 0.25), float(c[0] + 0.25), float(c[1] + 0.25))


def _grow(box, m: float) -> tuple[float, float, float, float]:
    return (box[0] - m, box[1] - m, box[2] + m, box[3] + m)


def _clip(box, W: float, D: float) -> tuple[float, float, float, float]:
    return (max(0.0, box[0]), max(0.0, box[1]), min(W, box[2]), min(D, box[3]))
