"""Named environment styles, and ``make_scene``: a whole room from (env, kind, rng).

``ENVIRONMENTS`` holds the built-in styles (kitchen, office, garage, ...). Any other
name is *not* an error: it is mapped, through a stable hash of the name
(BLAKE2b, not Python's salted ``hash``), to a procedural style of its own, so
``--env anything`` gives a new, reproducible environment. ``is_builtin`` tells
which is which.

A style fixes the look (palettes, patterns, lighting, the kinds of furniture);
the rng varies the room size, layout, objects and small colour jitter. The same
(env, kind, rng state) gives an identical Scene.

    scene = make_scene("kitchen", "push", np.random.default_rng(0))
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import replace

import numpy as np

from playful.synth import layout as lay
from playful.synth.config import KINDS
from playful.synth.furniture import BUILDERS, FREE_PIECES, WALL_PIECES, Mats
from playful.synth.scene import PATTERNS, Lighting, Material, Primitive, Scene, as_pose_tuple, translation_pose
from playful.synth.styles import BUILTIN, Style

log = logging.getLogger(__name__)

TARGET_COLOUR = (0.85, 0.05, 0.05)
ENVIRONMENTS: dict[str, Style] = {s.name: s for s in BUILTIN}


def is_builtin(env: str) -> bool:
    return env in ENVIRONMENTS


def style_for(env: str) -> Style:
    """The built-in style of that name, else the procedural style its name hashes to."""
    if not isinstance(env, str) or not env:
        raise ValueError(f"environment name must be a non-empty string, got {env!r}")
    if env in ENVIRONMENTS:
        return ENVIRONMENTS[env]
    log.debug("environment %r is not built in (%s); using its procedural style", env, ", ".join(ENVIRONMENTS))
    return procedural_style(env)


def procedural_style(env: str) -> Style:
    """A style drawn from an rng seeded by a stable hash of the name."""
    seed = int.from_bytes(hashlib.blake2b(env.encode("utf-8"), digest_size=8).digest(), "little")
    rng = np.random.default_rng(seed)

    def colour(sat=(0.2, 0.7), val=(0.35, 0.9)) -> tuple[float, float, float]:
        return _hsv(rng.uniform(0, 1), rng.uniform(*sat), rng.uniform(*val))

    def material(patterns, scale) -> Material:
        c = colour()
        c2 = tuple(float(v) for v in np.clip(np.asarray(c) * rng.uniform(0.4, 0.8) + rng.uniform(-0.1, 0.1, 3), 0, 1))
        return Material(c, str(rng.choice(patterns)), c2, float(rng.uniform(*scale)), int(rng.integers(1 << 16)))

    floor_p, wall_p = PATTERNS[1:], ("plain", "stripes", "tiles", "bricks", "noise", "dots", "wood")
    return Style(
        name=env,
        room=((rng.uniform(3.5, 5.0), rng.uniform(5.5, 8.0)), (rng.uniform(3.5, 5.0), rng.uniform(5.5, 8.0)),
              (2.5, rng.uniform(2.7, 3.3))),
        floors=tuple(material(floor_p, (0.15, 0.6)) for _ in range(2)),
        walls=tuple(material(wall_p, (0.1, 0.5)) for _ in range(3)),
        ceiling=Material(colour((0.0, 0.15), (0.75, 0.95))),
        body=tuple(material(("plain", "wood", "noise"), (0.05, 0.2)) for _ in range(2)),
        frame=tuple(Material(colour()) for _ in range(2)),
        soft=tuple(material(("plain", "noise", "stripes", "checker"), (0.05, 0.2)) for _ in range(2)),
        objects=tuple(colour((0.5, 1.0), (0.5, 1.0)) for _ in range(6)),
        pictures=tuple(material(("checker", "stripes", "dots", "noise", "plain"), (0.05, 0.3)) for _ in range(3)),
        wall_pieces=tuple(str(p) for p in rng.choice(WALL_PIECES, 4)),
        free_pieces=tuple(str(p) for p in rng.choice(FREE_PIECES, 3)),
        work_table=str(rng.choice(("table", "workbench", "coffee-table"))),
        table_share=float(rng.uniform(0.3, 0.9)),
        tint=tuple(float(v) for v in rng.uniform(0.85, 1.05, 3)),
        ambient=float(rng.uniform(0.35, 0.55)),
        diffuse=float(rng.uniform(0.45, 0.7)),
    )


def _hsv(h: float, s: float, v: float) -> tuple[float, float, float]:
    k = (np.array([5.0, 3.0, 1.0]) + h * 6) % 6
    return tuple(float(c) for c in v - v * s * np.clip(np.minimum(k, 4 - k), 0, 1))


def make_scene(env: str, kind: str, rng: np.random.Generator) -> Scene:
    """A room of style ``env`` set up for ``kind`` (play, push or stack); see the module docstring."""
    if kind not in KINDS:
        raise ValueError(f"kind {kind!r} is not valid; choose one of {', '.join(KINDS)}")
    style = style_for(env)
    room = tuple(float(rng.uniform(*r)) for r in style.room)
    layout = lay.Layout(room)
    mats = Mats(_jitter(_pick(style.body, rng), rng), _jitter(_pick(style.frame, rng), rng),
                _jitter(_pick(style.soft, rng), rng), style.objects)
    area = _task_area(layout, style, kind, mats, rng) if kind != "play" else None
    if kind == "play":  # keep the middle of the room open to walk
        W, D, _ = room
        layout.reserve((W / 2 - 0.6, D / 2 - 0.6, W / 2 + 0.6, D / 2 + 0.6))
    _furnish(layout, style, mats, rng)
    markers = lay.wall_markers(layout, rng, int(rng.integers(2, 5)))
    lay.wall_pictures(layout, rng, [_jitter(m, rng) for m in style.pictures], int(rng.integers(0, 3)))
    objects, target = _objects(layout, style, kind, area, rng)
    return Scene(
        env=env, room=room, floor=_jitter(_main(style.floors, rng), rng), walls=_walls(style, rng),
        ceiling=style.ceiling, furniture=tuple(layout.furniture), objects=tuple(objects), target=target,
        markers=tuple(markers), lighting=_lighting(style, rng),
        work_surface_z=None if area is None else float(area.surface_z),
        work_region=None if area is None else tuple(float(v) for v in area.region),
        start_region=None if area is None else area.start,
        support_surfaces=tuple(tuple(float(v) for v in s) for s in layout.surfaces),
    )


def _pick(options, rng):
    return options[int(rng.integers(len(options)))]


def _main(options, rng, share: float = 0.75):
    """The style's first option most of the time (it is the style's look), else another."""
    return options[0] if len(options) == 1 or rng.random() < share else _pick(options[1:], rng)


def _walls(style: Style, rng) -> tuple[Material, Material, Material, Material]:
    """All four walls alike, sometimes with one accent wall."""
    main = _jitter(_main(style.walls, rng), rng)
    walls = [main] * 4
    if len(style.walls) > 1 and rng.random() < 0.4:
        walls[int(rng.integers(4))] = _jitter(_pick(style.walls[1:], rng), rng)
    return tuple(walls)


def _jitter(m: Material, rng: np.random.Generator) -> Material:
    """The same material, a little lighter or darker and bigger or smaller, so rooms of a style vary."""
    gain = rng.uniform(0.9, 1.1) * (1 + rng.normal(0, 0.03, 3))
    return replace(m, colour=tuple(float(v) for v in np.clip(np.asarray(m.colour) * gain, 0, 1)),
                   scale=float(m.scale * rng.uniform(0.85, 1.15)), seed=int(rng.integers(1 << 16)))


def _lighting(style: Style, rng: np.random.Generator) -> Lighting:
    a = rng.uniform(-np.pi, np.pi)
    return Lighting(direction=(float(0.5 * np.cos(a)), float(0.5 * np.sin(a)), -1.0),
                    ambient=float(style.ambient * rng.uniform(0.92, 1.08)),
                    diffuse=float(style.diffuse * rng.uniform(0.92, 1.08)), tint=style.tint)


def _furnish(layout: lay.Layout, style: Style, mats: Mats, rng: np.random.Generator) -> None:
    """Two to five pieces along the walls, one to three in the open."""
    for _ in range(int(rng.integers(2, 6))):
        piece = BUILDERS[_pick(style.wall_pieces, rng)](rng, mats)
        for k in rng.permutation(4):
            if layout.place_on_wall(piece, int(k), rng, tries=4):
                break
    for _ in range(int(rng.integers(1, 4))):
        layout.place_free(BUILDERS[_pick(style.free_pieces, rng)](rng, mats), rng)


def _task_area(layout, style, kind, mats, rng) -> lay.TaskArea:
    gap = (0.3, 0.8) if kind == "push" else (0.2, 0.6)
    area = None
    if rng.random() < style.table_share:
        area = lay.task_on_table(layout, BUILDERS[style.work_table](rng, mats), rng, gap, keep=0.14)
    if area is None:
        area = lay.task_on_floor(layout, rng, gap)
    if area is None:
        raise ValueError(f"no room for a {kind} task in a {layout.room[0]:.1f} x {layout.room[1]:.1f} m room")
    return area


def _objects(layout, style, kind, area, rng) -> tuple[list[Primitive], Primitive | None]:
    colours = [c for c in style.objects if not (c[0] > 0.6 and max(c[1], c[2]) < 0.35)]  # nothing target-red
    colours = colours or [(0.2, 0.4, 0.8)]
    if kind == "play":
        wanted = [_small_object(f"object{i}", rng, colours) for i in range(int(rng.integers(4, 11)))]
        placed = lay.scatter(layout, wanted, rng)
        while len(placed) < 4:  # a crowded room: the floor always has space somewhere
            placed += lay.scatter(layout, [_small_object(f"object{len(placed)}", rng, colours)], rng, 1.0)
        return placed, None
    z, (x0, y0), (x1, y1) = area.surface_z, area.first, area.second
    if kind == "push":
        obj = _small_object("object0", rng, colours, shapes=("box", "cylinder"))
        r = float(rng.uniform(0.08, 0.12))
        # 1 mm above the surface; the renderer also lets flat decals win ties with what is under them.
        target = Primitive("target", "disk", (r, r, 0.0), Material(TARGET_COLOUR), translation_pose(x1, y1, z + 0.001))
        return [lay.rest_on(obj, x0, y0, z, rng.uniform(-np.pi, np.pi))], target
    top = _small_object("object0", rng, colours, shapes=("box", "cylinder"), scale=(0.022, 0.035))
    base = _base_object("object1", rng, colours, lay.footprint_radius(top))
    return [lay.rest_on(top, x0, y0, z, rng.uniform(-np.pi, np.pi)),
            lay.rest_on(base, x1, y1, z, rng.uniform(-np.pi, np.pi))], None


def _small_object(name, rng, colours, shapes=("box", "box", "cylinder", "cylinder", "sphere"),
                  scale=(0.025, 0.05)) -> Primitive:
    """A graspable thing 5-10 cm across (boxes, cans, balls), plain or lightly patterned."""
    shape = str(rng.choice(shapes))
    c = colours[int(rng.integers(len(colours)))]
    pattern = str(rng.choice(("plain", "plain", "plain", "stripes", "dots", "checker")))
    c2 = tuple(float(v) for v in np.clip(1.0 - np.asarray(c) * 0.8, 0, 1))
    material = Material(tuple(float(v) for v in c), pattern, c2, float(rng.uniform(0.02, 0.04)))
    a = float(rng.uniform(*scale))
    size = {"box": (a, a * rng.uniform(0.7, 1.0), a * rng.uniform(0.7, 1.3)),
            "cylinder": (a, a, a * rng.uniform(0.9, 1.6)), "sphere": (a, a, a)}[shape]
    return Primitive(name, shape, tuple(float(v) for v in size), material, as_pose_tuple(np.eye(4)), movable=True)


def _base_object(name, rng, colours, top_radius: float) -> Primitive:
    """A flat-topped block wide enough for ``top_radius`` to rest on."""
    c = colours[int(rng.integers(len(colours)))]
    half = max(0.05, top_radius + 0.015) + float(rng.uniform(0.0, 0.015))
    shape = str(rng.choice(("box", "cylinder")))
    size = (half, half, float(rng.uniform(0.03, 0.05)))  # box half extents, or cylinder radius and half height
    return Primitive(name, shape, size, Material(tuple(float(v) for v in c)), as_pose_tuple(np.eye(4)), movable=True)
