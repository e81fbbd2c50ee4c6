"""Environments: deterministic scenes that fit their task kind and look unlike each other."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from playful.synth.environments import ENVIRONMENTS, TARGET_COLOUR, is_builtin, make_scene, style_for
from playful.synth.render import Renderer
from playful.synth.scene import FrameState, Intrinsics
from tests.synth.helpers import look_at

ENVS = list(ENVIRONMENTS)
SEEDS = range(3)


def scene(env: str, kind: str, seed: int):
    return make_scene(env, kind, np.random.default_rng(seed))


def bottom(p) -> float:
    return float(p.position[2] - (p.size[0] if p.shape == "sphere" else p.size[2]))


def footprint(p) -> tuple[float, float, float, float]:
    """World xy box of a primitive standing upright (any turn about z)."""
    if p.shape == "box":
        R = np.abs(p.pose_matrix[:2, :2])
        hx, hy = R @ np.asarray(p.size[:2])
    else:
        hx = hy = p.size[0]
    x, y = p.position[:2]
    return x - hx, y - hy, x + hx, y + hy


def test_at_least_ten_builtin_styles():
    assert len(ENVS) >= 10
    assert {"kitchen", "office", "garage", "lounge", "lab", "studio", "workshop", "hallway", "bedroom",
            "classroom"} <= set(ENVS)


@pytest.mark.parametrize("kind", ["play", "push", "stack"])
def test_same_seed_same_scene_and_other_seeds_differ(kind):
    for env in ENVS:
        a, b, c = scene(env, kind, 5), scene(env, kind, 5), scene(env, kind, 6)
        assert a == b
        assert a != c


def test_unknown_names_map_to_their_own_stable_procedural_style():
    assert not is_builtin("attic-42") and is_builtin("kitchen")
    assert style_for("attic-42") == style_for("attic-42")
    assert style_for("attic-42") != style_for("attic-43")
    # Stable across interpreters (no salted hash): the same room in a fresh process.
    code = ("import numpy as np; from playful.synth.environments import make_scene; "
            "print(make_scene('attic-42', 'play', np.random.default_rng(1)).room)")
    runs = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                           env={"PYTHONHASHSEED": str(h), "PATH": ""}, timeout=300).stdout for h in (1, 2)}
    assert runs == {f"{scene('attic-42', 'play', 1).room}\n"}
    with pytest.raises(ValueError, match="kind"):
        make_scene("kitchen", "juggle", np.random.default_rng(0))


@pytest.mark.parametrize("kind", ["play", "push", "stack"])
def test_rooms_furniture_and_markers_are_well_formed(kind):
    for env in ENVS + ["attic-42", "basement"]:
        for seed in SEEDS:
            s = scene(env, kind, seed)
            W, D, H = s.room
            assert 2.9 <= W <= 8.0 and 2.9 <= D <= 8.0 and 2.4 <= H <= 3.5
            for p in s.furniture + s.objects:
                x0, y0, x1, y1 = footprint(p)
                assert -1e-6 <= x0 and x1 <= W + 1e-6 and -1e-6 <= y0 and y1 <= D + 1e-6, p.name
                assert bottom(p) >= -1e-6 and p.position[2] <= H
            assert len(s.markers) >= 1
            for m in s.markers:
                c = np.array(m.corners)
                to_wall = np.min(np.abs(np.concatenate([c[:, :2], np.array([W, D]) - c[:, :2]], axis=1)), axis=1)
                assert np.all(to_wall < 0.01), "every marker lies on a wall"
                assert np.all((c[:, 2] > 0.5) & (c[:, 2] < H))


def test_play_scenes_have_graspable_things_to_play_with():
    for env in ENVS:
        for seed in SEEDS:
            s = scene(env, "play", seed)
            assert 4 <= len(s.objects) <= 10 and s.target is None
            for o in s.objects:
                assert o.movable and 0.02 <= max(o.size) <= 0.08  # 4-16 cm across
                rests = [z for *_, z in s.support_surfaces] + [0.0]
                assert min(abs(bottom(o) - z) for z in rests) < 1e-6, "resting on a top or the floor"


def test_push_scenes_have_an_object_and_a_red_target_on_the_work_surface():
    for env in ENVS:
        for seed in SEEDS:
            s = scene(env, "push", seed)
            obj, t = s.objects[0], s.target
            assert len(s.objects) == 1 and t.shape == "disk" and t.material.colour == TARGET_COLOUR
            assert 0.08 <= t.size[0] <= 0.12 and 0.05 <= 2 * max(obj.size[:2]) <= 0.12
            assert 0.3 <= np.linalg.norm(obj.position[:2] - t.position[:2]) <= 0.8
            assert abs(bottom(obj) - s.work_surface_z) < 1e-6 and abs(t.position[2] - s.work_surface_z) < 0.005
            x0, y0, x1, y1 = s.work_region
            for p in (obj.position, t.position):
                assert x0 <= p[0] <= x1 and y0 <= p[1] <= y1


def test_stack_scenes_put_the_smaller_thing_nearer_the_start():
    for env in ENVS:
        for seed in SEEDS:
            s = scene(env, "stack", seed)
            a, b = s.objects[:2]
            assert 0.2 <= np.linalg.norm(a.position[:2] - b.position[:2]) <= 0.6
            assert abs(bottom(a) - s.work_surface_z) < 1e-6 and abs(bottom(b) - s.work_surface_z) < 1e-6
            reach_a = np.hypot(*a.size[:2]) if a.shape == "box" else a.size[0]
            assert min(b.size[:2]) >= reach_a, "objects[1]'s top holds objects[0]"
            x0, y0, x1, y1 = s.start_region
            start = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
            assert np.linalg.norm(start - a.position[:2]) < np.linalg.norm(start - b.position[:2])


@pytest.mark.parametrize("kind", ["push", "stack"])
def test_start_regions_are_open_floor_about_a_metre_from_the_task(kind):
    for env in ENVS:
        for seed in SEEDS:
            s = scene(env, kind, seed)
            x0, y0, x1, y1 = s.start_region
            W, D, _ = s.room
            assert 0.3 <= x0 < x1 <= W - 0.3 and 0.3 <= y0 < y1 <= D - 0.3
            for p in s.furniture:
                if p.position[2] + p.size[2] < 0.05:
                    continue  # rugs
                f = footprint(p)
                clear = f[2] <= x0 or f[0] >= x1 or f[3] <= y0 or f[1] >= y1
                assert clear, f"{env} {seed}: {p.name} in the start region"
            d = np.linalg.norm(np.array([(x0 + x1) / 2, (y0 + y1) / 2]) - s.objects[0].position[:2])
            assert 0.6 <= d <= 1.6


def colour_signature(env: str, seed: int) -> np.ndarray:
    """A normalised 4x4x4 RGB histogram of four views from the middle of the room."""
    s = scene(env, "play", seed)
    renderer = Renderer(s, Intrinsics.from_fov(96, 72, 90), texel_density=24)
    W, D, _ = s.room
    hist = np.zeros(64)
    for yaw in np.radians([0, 90, 180, 270]):
        centre = np.array([W / 2, D / 2, 1.4])
        T = look_at(centre, centre + np.array([np.cos(yaw), np.sin(yaw), -0.35]))
        rgb = renderer.render(FrameState(T, s.initial_object_poses(), 1.0)) // 64
        hist += np.bincount((rgb[..., 0] * 16 + rgb[..., 1] * 4 + rgb[..., 2]).ravel(), minlength=64)
    return hist / hist.sum()


@pytest.mark.slow
def test_environments_look_more_alike_within_a_style_than_across_styles():
    sig = {(env, seed): colour_signature(env, seed) for env in ENVS for seed in (0, 1)}
    within = [np.abs(sig[e, 0] - sig[e, 1]).sum() for e in ENVS]
    across = [np.abs(sig[a, s] - sig[b, s]).sum() for i, a in enumerate(ENVS) for b in ENVS[i + 1:] for s in (0, 1)]
    assert np.mean(within) < 0.5 * np.mean(across), (np.mean(within), np.mean(across))
    # And for most styles, their own other room is nearer than a typical other style.
    nearer = [np.abs(sig[e, 0] - sig[e, 1]).sum() < np.median([np.abs(sig[e, 0] - sig[o, 0]).sum()
                                                               for o in ENVS if o != e]) for e in ENVS]
    assert np.mean(nearer) >= 0.8
