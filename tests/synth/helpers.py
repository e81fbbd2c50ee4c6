"""Shared test scenes and measurements for the synth motion tests."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from playful.synth.scene import Material, Primitive, Scene, translation_pose

GREY = Material((0.5, 0.5, 0.5))
TABLE_TOP = 0.75


def room_scene(cube=(2.1, 2.3), can=(2.3, 2.6), target=(1.8, 2.7), cube_yaw=0.3) -> Scene:
    """A 6 x 5 m room: a table (top 0.75 m), a tall shelf, a rug, a cube and a can on the table."""
    table = Primitive("table", "box", (0.6, 0.4, TABLE_TOP / 2), GREY, translation_pose(2.0, 2.5, TABLE_TOP / 2))
    shelf = Primitive("shelf", "box", (0.4, 0.2, 0.9), GREY, translation_pose(5.0, 4.4, 0.9))
    rug = Primitive("rug", "disk", (0.8, 0.8, 0.0), GREY, translation_pose(4.0, 1.5, 0.005))
    objects = (Primitive("cube", "box", (0.03, 0.03, 0.03), GREY, translation_pose(*cube, TABLE_TOP + 0.03, cube_yaw), True),
               Primitive("can", "cylinder", (0.035, 0.035, 0.06), GREY, translation_pose(*can, TABLE_TOP + 0.06), True))
    disk = Primitive("target", "disk", (0.06, 0.06, 0.0), GREY, translation_pose(*target, TABLE_TOP + 0.001))
    return Scene("test", (6.0, 5.0, 2.8), GREY, (GREY,) * 4, GREY, (table, shelf, rug), objects, disk)


@dataclass(frozen=True)
class StagedScene(Scene):
    """Declares the layout hints itself, so tests run whether or not Scene has them yet."""

    work_surface_z: float | None = None
    start_region: tuple[float, float, float, float] | None = None
    support_surfaces: tuple[tuple[float, float, float, float, float], ...] = ()


def staged(base: Scene, **hints) -> Scene:
    """``base`` with layout hints (work_surface_z, start_region, support_surfaces) set."""
    keep = {f.name: getattr(base, f.name) for f in fields(base) if f.name not in hints}
    return StagedScene(**keep, **hints)


def grasp_points(scene: Scene, T_wc: np.ndarray) -> np.ndarray:
    """(N, 3) world position of the grabber's grasp point."""
    return T_wc[:, :3, 3] + T_wc[:, :3, :3] @ np.asarray(scene.grabber.grasp_point)


def pitch_deg(T_wc: np.ndarray) -> np.ndarray:
    return np.degrees(np.arcsin(-T_wc[:, 2, 2]))  # optical axis below the horizon
