"""The built-in environment styles: palettes, patterns, lighting and furniture of each.

A :class:`Style` is data only; ``environments.make_scene`` draws a room from it.
Materials here are the style's candidates; each scene picks some and jitters
their colour and scale a little.
"""

from __future__ import annotations

from dataclasses import dataclass

from playful.synth.scene import Material as M


@dataclass(frozen=True)
class Style:
    name: str
    room: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]  # ranges of W, D, H (m)
    floors: tuple[M, ...]
    walls: tuple[M, ...]
    ceiling: M
    body: tuple[M, ...]  # furniture bodies and tops
    frame: tuple[M, ...]  # legs, frames, panels
    soft: tuple[M, ...]  # sofas, beds
    objects: tuple[tuple[float, float, float], ...]  # colours of the small movable things
    pictures: tuple[M, ...]  # panels hung on the walls
    wall_pieces: tuple[str, ...]  # furniture.BUILDERS names, drawn with replacement
    free_pieces: tuple[str, ...]
    work_table: str  # the piece push and stack happen on, when not on the floor
    table_share: float  # probability that push and stack happen on ``work_table``
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.45
    diffuse: float = 0.6


OAK, WALNUT, PINE = (
    M((0.62, 0.43, 0.24), "wood", (0.45, 0.29, 0.14), 0.12),
    M((0.33, 0.2, 0.12), "wood", (0.22, 0.12, 0.07), 0.1),
    M((0.78, 0.62, 0.4), "wood", (0.62, 0.46, 0.26), 0.15),
)
STEEL, BLACK, WHITE = M((0.55, 0.56, 0.58)), M((0.08, 0.08, 0.09)), M((0.86, 0.86, 0.84))

BUILTIN = (
    Style(
        "kitchen",
        ((3.5, 5.5), (3.5, 5.0), (2.5, 2.8)),
        floors=(
            M((0.85, 0.85, 0.82), "checker", (0.12, 0.12, 0.14), 0.3),
            M((0.8, 0.8, 0.76), "checker", (0.25, 0.22, 0.2), 0.4),
        ),
        walls=(
            M((0.92, 0.92, 0.88), "tiles", (0.6, 0.62, 0.6), 0.15),
            M((0.9, 0.88, 0.78), "tiles", (0.55, 0.55, 0.5), 0.2),
        ),
        ceiling=M((0.95, 0.95, 0.93)),
        body=(PINE, M((0.9, 0.9, 0.88))),
        frame=(M((0.45, 0.6, 0.5)), WHITE),
        soft=(M((0.8, 0.3, 0.2), "checker", (0.95, 0.95, 0.9), 0.08),),
        objects=((0.95, 0.55, 0.05), (0.95, 0.85, 0.1), (0.3, 0.7, 0.2), (0.9, 0.9, 0.85), (0.2, 0.45, 0.8)),
        pictures=(M((0.9, 0.8, 0.3), "dots", (0.8, 0.2, 0.1), 0.08),),
        wall_pieces=("counter", "counter", "cabinet", "shelf"),
        free_pieces=("round-table", "stool", "chair"),
        work_table="table",
        table_share=0.8,
        tint=(1.0, 0.96, 0.88),
        ambient=0.5,
        diffuse=0.55,
    ),
    Style(
        "office",
        ((4.0, 7.0), (4.0, 6.0), (2.6, 3.0)),
        floors=(
            M((0.38, 0.4, 0.45), "noise", (0.28, 0.3, 0.34), 0.1),
            M((0.36, 0.38, 0.44), "tiles", (0.3, 0.32, 0.36), 0.5),
        ),
        walls=(M((0.74, 0.8, 0.86)), M((0.8, 0.83, 0.86))),
        ceiling=M((0.92, 0.93, 0.95), "tiles", (0.7, 0.7, 0.72), 0.6),
        body=(M((0.85, 0.84, 0.8)), OAK),
        frame=(STEEL, BLACK),
        soft=(M((0.2, 0.25, 0.4), "noise", (0.15, 0.18, 0.3), 0.05),),
        objects=((0.15, 0.15, 0.18), (0.2, 0.4, 0.85), (0.9, 0.9, 0.9), (0.95, 0.75, 0.1), (0.3, 0.6, 0.3)),
        pictures=(M((0.95, 0.95, 0.95)), M((0.2, 0.3, 0.5), "stripes", (0.9, 0.9, 0.9), 0.2)),
        wall_pieces=("desk", "desk", "shelf", "cabinet"),
        free_pieces=("chair", "plant", "desk"),
        work_table="table",
        table_share=0.85,
        tint=(0.95, 0.98, 1.04),
        ambient=0.5,
        diffuse=0.5,
    ),
    Style(
        "garage",
        ((4.5, 7.5), (4.5, 7.0), (2.6, 3.2)),
        floors=(M((0.45, 0.45, 0.43), "noise", (0.32, 0.32, 0.31), 0.3),),
        walls=(
            M((0.55, 0.3, 0.22), "bricks", (0.7, 0.68, 0.62), 0.3),
            M((0.5, 0.32, 0.25), "bricks", (0.45, 0.43, 0.4), 0.25),
        ),
        ceiling=M((0.6, 0.6, 0.6)),
        body=(M((0.7, 0.1, 0.08)), M((0.35, 0.36, 0.38))),
        frame=(STEEL, M((0.2, 0.22, 0.25))),
        soft=(M((0.3, 0.3, 0.25)),),
        objects=((0.95, 0.8, 0.05), (0.95, 0.45, 0.05), (0.1, 0.1, 0.1), (0.2, 0.5, 0.7)),
        pictures=(M((0.95, 0.85, 0.1), "stripes", (0.1, 0.1, 0.1), 0.15),),
        wall_pieces=("workbench", "shelf", "crates", "cabinet"),
        free_pieces=("crates", "stool"),
        work_table="workbench",
        table_share=0.5,
        tint=(1.0, 0.96, 0.82),
        ambient=0.4,
        diffuse=0.65,
    ),
    Style(
        "lounge",
        ((4.0, 7.0), (4.0, 6.5), (2.5, 2.9)),
        floors=(WALNUT, M((0.4, 0.24, 0.15), "noise", (0.3, 0.18, 0.12), 0.08)),
        walls=(M((0.72, 0.8, 0.65), "stripes", (0.85, 0.86, 0.75), 0.25), M((0.7, 0.78, 0.62))),
        ceiling=M((0.95, 0.93, 0.9)),
        body=(WALNUT, OAK),
        frame=(BLACK, WALNUT),
        soft=(M((0.5, 0.2, 0.25), "noise", (0.4, 0.15, 0.2), 0.05), M((0.35, 0.45, 0.55))),
        objects=((0.9, 0.9, 0.85), (0.8, 0.6, 0.2), (0.3, 0.6, 0.7), (0.6, 0.3, 0.6), (0.95, 0.8, 0.3)),
        pictures=(
            M((0.3, 0.5, 0.8), "noise", (0.9, 0.7, 0.3), 0.2),
            M((0.9, 0.9, 0.8), "checker", (0.2, 0.2, 0.2), 0.1),
        ),
        wall_pieces=("sofa", "shelf", "cabinet"),
        free_pieces=("coffee-table", "lamp", "plant"),
        work_table="coffee-table",
        table_share=0.6,
        tint=(1.05, 0.95, 0.84),
        ambient=0.42,
        diffuse=0.6,
    ),
    Style(
        "lab",
        ((4.0, 7.0), (4.0, 7.0), (2.8, 3.2)),
        floors=(M((0.88, 0.9, 0.9), "tiles", (0.7, 0.72, 0.74), 0.6),),
        walls=(M((0.95, 0.96, 0.97)), M((0.85, 0.9, 0.92))),
        ceiling=M((0.97, 0.97, 0.98)),
        body=(M((0.95, 0.95, 0.95)), M((0.2, 0.2, 0.22))),
        frame=(STEEL, WHITE),
        soft=(M((0.3, 0.5, 0.6)),),
        objects=((0.2, 0.5, 0.9), (0.9, 0.9, 0.95), (0.1, 0.7, 0.6), (0.95, 0.6, 0.1)),
        pictures=(M((0.95, 0.95, 0.95), "tiles", (0.5, 0.6, 0.9), 0.05),),
        wall_pieces=("workbench", "workbench", "cabinet", "shelf"),
        free_pieces=("stool", "workbench"),
        work_table="workbench",
        table_share=0.9,
        tint=(0.93, 0.98, 1.06),
        ambient=0.55,
        diffuse=0.5,
    ),
    Style(
        "studio",
        ((4.0, 8.0), (4.0, 8.0), (3.0, 3.5)),
        floors=(
            M((0.15, 0.15, 0.16), "noise", (0.1, 0.1, 0.11), 0.5),
            M((0.2, 0.18, 0.17), "wood", (0.12, 0.1, 0.1), 0.2),
        ),
        walls=(M((0.1, 0.55, 0.6)), M((0.45, 0.25, 0.55)), M((0.12, 0.45, 0.55))),
        ceiling=M((0.2, 0.2, 0.22)),
        body=(BLACK, WHITE),
        frame=(BLACK, STEEL),
        soft=(M((0.9, 0.2, 0.4)),),
        objects=((0.95, 0.95, 0.2), (0.1, 0.8, 0.9), (0.95, 0.4, 0.7), (0.5, 0.9, 0.3), (1.0, 1.0, 1.0)),
        pictures=(
            M((0.95, 0.3, 0.5), "stripes", (0.2, 0.2, 0.8), 0.3),
            M((0.9, 0.9, 0.1), "dots", (0.1, 0.1, 0.1), 0.1),
        ),
        wall_pieces=("crates", "cabinet", "sofa"),
        free_pieces=("lamp", "stool", "table"),
        work_table="table",
        table_share=0.5,
        tint=(1.0, 0.92, 1.02),
        ambient=0.38,
        diffuse=0.7,
    ),
    Style(
        "workshop",
        ((4.0, 7.0), (4.0, 7.0), (2.6, 3.2)),
        floors=(
            M((0.5, 0.4, 0.3), "wood", (0.38, 0.3, 0.22), 0.2),
            M((0.48, 0.42, 0.34), "noise", (0.38, 0.32, 0.25), 0.2),
        ),
        walls=(
            M((0.68, 0.5, 0.32), "wood", (0.52, 0.36, 0.22), 0.2),
            M((0.6, 0.45, 0.3), "wood", (0.45, 0.3, 0.2), 0.3),
        ),
        ceiling=M((0.7, 0.65, 0.58)),
        body=(OAK, PINE),
        frame=(M((0.25, 0.3, 0.2)), STEEL),
        soft=(M((0.4, 0.35, 0.3)),),
        objects=((0.9, 0.3, 0.1), (0.2, 0.3, 0.6), (0.8, 0.75, 0.2), (0.3, 0.3, 0.3), (0.4, 0.65, 0.3)),
        pictures=(M((0.3, 0.35, 0.3), "dots", (0.7, 0.7, 0.6), 0.05),),
        wall_pieces=("workbench", "shelf", "crates"),
        free_pieces=("workbench", "stool", "crates"),
        work_table="workbench",
        table_share=0.7,
        tint=(1.04, 0.97, 0.86),
        ambient=0.42,
        diffuse=0.62,
    ),
    Style(
        "hallway",
        ((3.0, 3.6), (6.0, 8.0), (2.5, 2.8)),
        floors=(
            M((0.8, 0.78, 0.72), "checker", (0.35, 0.3, 0.28), 0.4),
            M((0.75, 0.72, 0.66), "checker", (0.4, 0.35, 0.32), 0.3),
        ),
        walls=(M((0.8, 0.82, 0.7), "stripes", (0.7, 0.72, 0.6), 0.12), M((0.78, 0.8, 0.68))),
        ceiling=M((0.93, 0.93, 0.9)),
        body=(WALNUT, WHITE),
        frame=(BLACK, OAK),
        soft=(M((0.3, 0.4, 0.3)),),
        objects=((0.7, 0.2, 0.5), (0.2, 0.6, 0.8), (0.9, 0.7, 0.2), (0.9, 0.9, 0.9)),
        pictures=(
            M((0.6, 0.4, 0.2), "noise", (0.2, 0.3, 0.5), 0.3),
            M((0.1, 0.1, 0.1), "checker", (0.9, 0.9, 0.9), 0.15),
        ),
        wall_pieces=("cabinet", "shelf", "cabinet"),
        free_pieces=("plant", "lamp"),
        work_table="coffee-table",
        table_share=0.3,
        tint=(1.0, 0.97, 0.92),
        ambient=0.45,
        diffuse=0.55,
    ),
    Style(
        "bedroom",
        ((3.5, 5.5), (3.5, 5.5), (2.5, 2.7)),
        floors=(
            M((0.75, 0.68, 0.58), "noise", (0.65, 0.58, 0.5), 0.06),
            M((0.7, 0.62, 0.55), "noise", (0.6, 0.52, 0.48), 0.1),
        ),
        walls=(M((0.95, 0.85, 0.85), "dots", (0.85, 0.65, 0.7), 0.12), M((0.92, 0.8, 0.82))),
        ceiling=M((0.96, 0.95, 0.95)),
        body=(PINE, WHITE),
        frame=(WHITE, OAK),
        soft=(M((0.9, 0.9, 0.95), "stripes", (0.6, 0.7, 0.9), 0.1), M((0.85, 0.6, 0.65))),
        objects=((0.95, 0.6, 0.7), (0.4, 0.7, 0.95), (0.95, 0.9, 0.5), (0.6, 0.85, 0.6)),
        pictures=(M((0.8, 0.7, 0.95), "dots", (0.95, 0.95, 0.95), 0.06),),
        wall_pieces=("bed", "wardrobe", "desk", "cabinet"),
        free_pieces=("chair", "lamp", "plant"),
        work_table="table",
        table_share=0.4,
        tint=(1.04, 0.96, 0.92),
        ambient=0.48,
        diffuse=0.5,
    ),
    Style(
        "classroom",
        ((5.0, 8.0), (5.0, 8.0), (2.8, 3.2)),
        floors=(
            M((0.55, 0.65, 0.55), "tiles", (0.45, 0.52, 0.45), 0.4),
            M((0.5, 0.6, 0.52), "checker", (0.45, 0.5, 0.45), 0.4),
        ),
        walls=(M((0.93, 0.9, 0.78)), M((0.88, 0.86, 0.72))),
        ceiling=M((0.95, 0.95, 0.95), "tiles", (0.8, 0.8, 0.8), 0.6),
        body=(OAK, M((0.3, 0.5, 0.75))),
        frame=(STEEL, M((0.2, 0.3, 0.5))),
        soft=(M((0.5, 0.5, 0.6)),),
        objects=((0.95, 0.2, 0.6), (0.1, 0.5, 0.95), (0.95, 0.85, 0.05), (0.2, 0.8, 0.3), (0.95, 0.5, 0.05)),
        pictures=(M((0.15, 0.3, 0.2), "noise", (0.2, 0.35, 0.25), 0.3), M((0.95, 0.95, 0.95))),
        wall_pieces=("shelf", "cabinet", "desk"),
        free_pieces=("table", "chair", "table", "chair"),
        work_table="table",
        table_share=0.8,
        tint=(1.0, 1.0, 0.97),
        ambient=0.55,
        diffuse=0.5,
    ),
    Style(
        "library",
        ((4.5, 8.0), (4.5, 7.0), (2.8, 3.4)),
        floors=(
            M((0.5, 0.32, 0.18), "checker", (0.35, 0.22, 0.12), 0.35),
            M((0.45, 0.28, 0.15), "wood", (0.3, 0.18, 0.1), 0.15),
        ),
        walls=(M((0.2, 0.35, 0.25)), M((0.22, 0.32, 0.24), "stripes", (0.16, 0.26, 0.2), 0.2)),
        ceiling=M((0.85, 0.8, 0.7)),
        body=(WALNUT,),
        frame=(WALNUT, BLACK),
        soft=(M((0.5, 0.15, 0.15)),),
        objects=((0.85, 0.75, 0.5), (0.3, 0.2, 0.5), (0.2, 0.45, 0.3), (0.7, 0.5, 0.2)),
        pictures=(M((0.7, 0.55, 0.3), "noise", (0.3, 0.2, 0.1), 0.2),),
        wall_pieces=("shelf", "shelf", "shelf", "cabinet"),
        free_pieces=("table", "chair", "lamp"),
        work_table="table",
        table_share=0.8,
        tint=(1.06, 0.96, 0.82),
        ambient=0.4,
        diffuse=0.58,
    ),
    Style(
        "playroom",
        ((3.5, 6.0), (3.5, 6.0), (2.5, 2.8)),
        floors=(
            M((0.2, 0.45, 0.85), "checker", (0.95, 0.85, 0.2), 0.5),
            M((0.25, 0.5, 0.85), "tiles", (0.95, 0.85, 0.2), 0.5),
        ),
        walls=(
            M((0.98, 0.9, 0.6), "stripes", (0.95, 0.7, 0.75), 0.3),
            M((0.95, 0.88, 0.62), "dots", (0.95, 0.7, 0.75), 0.2),
        ),
        ceiling=M((0.98, 0.98, 0.95)),
        body=(M((0.95, 0.75, 0.1)), M((0.2, 0.6, 0.9))),
        frame=(M((0.9, 0.3, 0.3)), WHITE),
        soft=(M((0.6, 0.3, 0.8), "dots", (0.95, 0.9, 0.3), 0.1),),
        objects=((0.95, 0.2, 0.7), (0.1, 0.6, 0.95), (0.95, 0.9, 0.1), (0.2, 0.85, 0.2), (0.95, 0.5, 0.0)),
        pictures=(M((0.9, 0.5, 0.1), "checker", (0.2, 0.6, 0.9), 0.1),),
        wall_pieces=("crates", "shelf", "cabinet"),
        free_pieces=("coffee-table", "stool", "crates"),
        work_table="coffee-table",
        table_share=0.4,
        tint=(1.0, 1.0, 1.0),
        ambient=0.52,
        diffuse=0.55,
    ),
)
