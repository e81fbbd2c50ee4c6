"""Furniture pieces built from boxes and cylinders, in a piece frame, before placement.

Piece frame: origin on the floor at the footprint's centre, x along the wall it
may stand against, y out of that wall into the room (its front), z up. Parts
are axis-aligned in that frame; ``layout.py`` turns the whole piece about z and
moves it into the room. ``surfaces`` are flat tops things may rest on.

Every builder is ``builder(rng, mats) -> Piece``; ``BUILDERS`` lists them by name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from playful.synth.scene import Material


@dataclass(frozen=True)
class Mats:
    """The materials a piece is made of: main body, secondary (legs, frames), soft (fabric)."""

    body: Material
    frame: Material
    soft: Material
    extra: tuple[tuple[float, float, float], ...] = ((0.8, 0.8, 0.8),)  # colours for small decorations


@dataclass
class Piece:
    name: str
    half: tuple[float, float]  # footprint half extents (x, y)
    height: float
    parts: list[tuple[str, str, tuple[float, float, float], Material, tuple[float, float, float]]] = \
        field(default_factory=list)  # (name, shape, size, material, centre) in the piece frame
    surfaces: list[tuple[float, float, float, float, float]] = field(default_factory=list)  # x0 y0 x1 y1 z

    def box(self, name, half, material, centre) -> None:
        self.parts.append((f"{self.name}-{name}", "box", tuple(half), material, tuple(centre)))

    def cyl(self, name, radius, half_h, material, centre) -> None:
        self.parts.append((f"{self.name}-{name}", "cylinder", (radius, radius, half_h), material, tuple(centre)))

    def top(self, z: float, inset: float = 0.04, half: tuple[float, float] | None = None, at=(0.0, 0.0)) -> None:
        hx, hy = half or self.half
        self.surfaces.append((at[0] - hx + inset, at[1] - hy + inset, at[0] + hx - inset, at[1] + hy - inset, z))


def _legs(p: Piece, hx, hy, h, m, r=0.025, round_legs=False) -> None:
    for i, (sx, sy) in enumerate(((-1, -1), (1, -1), (-1, 1), (1, 1))):
        c = (sx * (hx - r - 0.02), sy * (hy - r - 0.02), h / 2)
        if round_legs:
            p.cyl(f"leg{i}", r, h / 2, m, c)
        else:
            p.box(f"leg{i}", (r, r, h / 2), m, c)


def table(rng, m: Mats, low: bool = False) -> Piece:
    w, d = rng.uniform(1.0, 1.7), rng.uniform(0.75, 1.0)
    h = rng.uniform(0.4, 0.5) if low else rng.uniform(0.72, 0.78)
    p = Piece("coffee-table" if low else "table", (w / 2, d / 2), h)
    p.box("top", (w / 2, d / 2, 0.02), m.body, (0, 0, h - 0.02))
    _legs(p, w / 2, d / 2, h - 0.04, m.frame, round_legs=bool(rng.random() < 0.5))
    p.top(h)
    return p


def round_table(rng, m: Mats) -> Piece:
    r, h = rng.uniform(0.4, 0.6), rng.uniform(0.72, 0.76)
    p = Piece("round-table", (r, r), h)
    p.cyl("top", r, 0.02, m.body, (0, 0, h - 0.02))
    p.cyl("pillar", 0.05, (h - 0.06) / 2, m.frame, (0, 0, 0.02 + (h - 0.06) / 2))
    p.cyl("foot", r * 0.55, 0.01, m.frame, (0, 0, 0.01))
    p.top(h, half=(r * 0.7, r * 0.7), inset=0.0)
    return p


def desk(rng, m: Mats) -> Piece:
    w, d, h = rng.uniform(1.1, 1.6), rng.uniform(0.6, 0.75), rng.uniform(0.72, 0.76)
    p = Piece("desk", (w / 2, d / 2), h)
    p.box("top", (w / 2, d / 2, 0.02), m.body, (0, 0, h - 0.02))
    for i, sx in enumerate((-1, 1)):
        p.box(f"side{i}", (0.015, d / 2 - 0.02, (h - 0.04) / 2), m.frame, (sx * (w / 2 - 0.03), 0, (h - 0.04) / 2))
    p.box("drawers", (0.2, d / 2 - 0.05, 0.25), m.frame, (w / 2 - 0.25, 0, h - 0.3))
    p.top(h)
    return p


def counter(rng, m: Mats) -> Piece:
    w, d, h = rng.uniform(1.4, 2.4), rng.uniform(0.55, 0.65), rng.uniform(0.88, 0.92)
    p = Piece("counter", (w / 2, d / 2), h)
    p.box("body", (w / 2, d / 2 - 0.02, (h - 0.04) / 2), m.frame, (0, -0.02, (h - 0.04) / 2))
    p.box("top", (w / 2, d / 2, 0.02), m.body, (0, 0, h - 0.02))
    p.top(h)
    return p


def cabinet(rng, m: Mats) -> Piece:
    w, d, h = rng.uniform(0.6, 1.2), rng.uniform(0.4, 0.5), rng.uniform(0.8, 1.1)
    p = Piece("cabinet", (w / 2, d / 2), h)
    p.box("body", (w / 2, d / 2, (h - 0.03) / 2), m.body, (0, 0, (h - 0.03) / 2))
    p.box("top", (w / 2 + 0.01, d / 2 + 0.01, 0.015), m.frame, (0, 0, h - 0.015))
    p.top(h)
    return p


def wardrobe(rng, m: Mats) -> Piece:
    w, d, h = rng.uniform(0.9, 1.5), rng.uniform(0.55, 0.62), rng.uniform(1.9, 2.1)
    p = Piece("wardrobe", (w / 2, d / 2), h)
    p.box("body", (w / 2, d / 2 - 0.01, h / 2), m.body, (0, -0.01, h / 2))
    p.box("door", (w / 2 - 0.03, 0.01, h / 2 - 0.05), m.frame, (0, d / 2 - 0.01, h / 2))
    return p


def shelf(rng, m: Mats) -> Piece:
    w, d, h = rng.uniform(0.8, 1.2), rng.uniform(0.3, 0.4), rng.uniform(1.5, 2.0)
    p = Piece("shelf", (w / 2, d / 2), h)
    for i, sx in enumerate((-1, 1)):
        p.box(f"side{i}", (0.015, d / 2, h / 2), m.body, (sx * (w / 2 - 0.015), 0, h / 2))
    p.box("back", (w / 2 - 0.03, 0.008, h / 2), m.frame, (0, -d / 2 + 0.008, h / 2))
    levels = int(rng.integers(3, 5))
    for i in range(levels + 1):
        z = 0.05 + i * (h - 0.07) / levels
        p.box(f"board{i}", (w / 2 - 0.03, d / 2 - 0.01, 0.01), m.body, (0, 0.005, z))
        x0 = -w / 2 + 0.03
        if 0 < i < levels and rng.random() < 0.6:  # a row of books at the left of some boards
            for k in range(int(rng.integers(3, 7))):
                bh = rng.uniform(0.09, 0.13)
                colour = m.extra[int(rng.integers(len(m.extra)))]
                p.box(f"book{i}-{k}", (0.015, 0.08, bh), Material(colour), (x0 + 0.03 + k * 0.035, 0, z + 0.01 + bh))
                x1 = x0 + 0.06 + k * 0.035
            x0 = x1
        if i < levels:
            p.surfaces.append((x0 + 0.03, -d / 2 + 0.04, w / 2 - 0.06, d / 2 - 0.04, z + 0.01))
    return p


def sofa(rng, m: Mats) -> Piece:
    w, d = rng.uniform(1.6, 2.2), rng.uniform(0.8, 0.95)
    p = Piece("sofa", (w / 2, d / 2), 0.8)
    p.box("seat", (w / 2 - 0.1, d / 2 - 0.1, 0.21), m.soft, (0, 0.1, 0.21))
    p.box("back", (w / 2, 0.1, 0.4), m.soft, (0, -d / 2 + 0.1, 0.4))
    for i, sx in enumerate((-1, 1)):
        p.box(f"arm{i}", (0.1, d / 2 - 0.1, 0.3), m.soft, (sx * (w / 2 - 0.1), 0.1, 0.3))
    return p


def bed(rng, m: Mats) -> Piece:
    w, length = rng.uniform(1.0, 1.7), rng.uniform(1.9, 2.1)
    p = Piece("bed", (w / 2, length / 2), 0.55)
    p.box("base", (w / 2, length / 2, 0.15), m.body, (0, 0, 0.15))
    p.box("mattress", (w / 2 - 0.03, length / 2 - 0.05, 0.1), m.soft, (0, 0.02, 0.4))
    p.box("head", (w / 2, 0.03, 0.45), m.body, (0, -length / 2 + 0.03, 0.45))
    p.box("pillow", (w / 2 - 0.15, 0.15, 0.05), Material(m.extra[0]), (0, -length / 2 + 0.25, 0.55))
    return p


def chair(rng, m: Mats) -> Piece:
    s, h = rng.uniform(0.2, 0.24), rng.uniform(0.43, 0.47)
    p = Piece("chair", (s, s), 0.9)
    p.box("seat", (s, s, 0.02), m.body, (0, 0, h))
    p.box("back", (s, 0.015, 0.2), m.body, (0, -s + 0.015, h + 0.25))
    _legs(p, s + 0.02, s + 0.02, h - 0.02, m.frame, r=0.015)
    return p


def stool(rng, m: Mats) -> Piece:
    r, h = rng.uniform(0.15, 0.2), rng.uniform(0.45, 0.7)
    p = Piece("stool", (r, r), h)
    p.cyl("seat", r, 0.025, m.body, (0, 0, h - 0.025))
    p.cyl("leg", 0.03, (h - 0.05) / 2, m.frame, (0, 0, (h - 0.05) / 2))
    p.cyl("foot", r * 0.8, 0.01, m.frame, (0, 0, 0.01))
    return p


def crates(rng, m: Mats) -> Piece:
    n = int(rng.integers(1, 4))
    w = rng.uniform(0.3, 0.5)
    p = Piece("crates", (w, w * 0.8), 0.0)
    z = 0.0
    for i in range(n):
        hx, hy, hz = w * rng.uniform(0.7, 1.0), w * 0.8 * rng.uniform(0.7, 1.0), rng.uniform(0.15, 0.25)
        p.box(f"crate{i}", (hx, hy, hz), m.frame if i % 2 else m.body, (rng.uniform(-0.03, 0.03), 0, z + hz))
        z += 2 * hz
    p.height = z
    return p


def workbench(rng, m: Mats) -> Piece:
    w, d, h = rng.uniform(1.3, 2.0), rng.uniform(0.7, 0.9), rng.uniform(0.85, 0.92)
    p = Piece("workbench", (w / 2, d / 2), h)
    p.box("top", (w / 2, d / 2, 0.03), m.body, (0, 0, h - 0.03))
    _legs(p, w / 2, d / 2, h - 0.06, m.frame, r=0.03)
    p.box("shelf", (w / 2 - 0.08, d / 2 - 0.08, 0.012), m.frame, (0, 0, 0.2))
    p.top(h)
    return p


def plant(rng, m: Mats) -> Piece:
    r, h = rng.uniform(0.12, 0.2), rng.uniform(0.25, 0.4)
    p = Piece("plant", (r, r), h + 0.5)
    p.cyl("pot", r, h / 2, m.frame, (0, 0, h / 2))
    green = (rng.uniform(0.05, 0.2), rng.uniform(0.3, 0.5), rng.uniform(0.05, 0.15))
    leaves = rng.uniform(0.25, 0.35)
    foliage = Material(green, "noise", tuple(c * 0.5 for c in green), 0.08)
    p.parts.append(("plant-leaves", "sphere", (leaves,) * 3, foliage, (0, 0, h + leaves * 0.8)))
    p.half = (leaves, leaves)
    return p


def lamp(rng, m: Mats) -> Piece:
    h = rng.uniform(1.4, 1.7)
    p = Piece("lamp", (0.2, 0.2), h)
    p.cyl("foot", 0.15, 0.015, m.frame, (0, 0, 0.015))
    p.cyl("pole", 0.015, h / 2, m.frame, (0, 0, h / 2))
    p.cyl("shade", 0.2, 0.12, Material(m.extra[0]), (0, 0, h - 0.1))
    return p


BUILDERS: dict[str, Callable[..., Piece]] = {
    "table": table, "coffee-table": lambda rng, m: table(rng, m, low=True), "round-table": round_table,
    "desk": desk, "counter": counter, "cabinet": cabinet, "wardrobe": wardrobe, "shelf": shelf, "sofa": sofa,
    "bed": bed, "chair": chair, "stool": stool, "crates": crates, "workbench": workbench, "plant": plant,
    "lamp": lamp,
}
WALL_PIECES = ("desk", "counter", "cabinet", "wardrobe", "shelf", "sofa", "bed", "workbench", "crates")
FREE_PIECES = ("table", "coffee-table", "round-table", "chair", "stool", "crates", "plant", "lamp", "workbench")
