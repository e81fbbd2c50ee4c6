"""Expert demonstrations of the downstream tasks: *push* onto the red target, *stack* two objects.

Every demonstration starts 0.8-1.5 m from the work area, looking at it, and plans
its path from where the objects and the target are, so the action can be read
from the image; speed, path curvature, pitch, roll and tremor vary with the rng.

* push: the gripper stays closed (0) throughout; the closed fingers make a flat
  pusher. The object slides along the straight line to the target's centre.
* stack: the gripper opens on the approach, closes on objects[0], and opens
  again once objects[0] rests on objects[1].

A demonstration lasts as long as it needs (about 3-8 s), see ``motion.make_episode``.
"""

from __future__ import annotations

import numpy as np

from playful.geometry import wrap_angle
from playful.synth.play import (
    Footprints,
    _heading,
    half_height,
    reach_along,
    work_surface_z,
)
from playful.synth.scene import Scene
from playful.synth.trajectory import (
    STILL,
    Grasp,
    Push,
    Release,
    Script,
    grasp_to_camera,
)

PRE = 0.12  # m the grasp point stays behind an object before the last, slow move in


def _unit(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw), np.sin(yaw), 0.0])


def _region(scene: Scene) -> tuple[np.ndarray, np.ndarray] | None:
    """(lo, hi) xy of ``scene.start_region`` if present: ((x0, y0), (x1, y1)) or (x0, y0, x1, y1)."""
    region = getattr(scene, "start_region", None)
    if region is None:
        return None
    arr = np.asarray(region, dtype=np.float64)
    lo, hi = (arr[0, :2], arr[1, :2]) if arr.ndim == 2 else (arr[:2], arr[2:4])
    return np.minimum(lo, hi), np.maximum(lo, hi)


def _start(scene: Scene, focus: np.ndarray, toward: np.ndarray,
           rng: np.random.Generator) -> tuple[np.ndarray, float, float]:
    """Camera centre (3,), yaw, pitch: 0.8-1.5 m from ``focus``, opposite ``toward``, looking at it."""
    (W, D), region = scene.room[:2], _region(scene)
    if region is not None:
        xy = rng.uniform(region[0], region[1], (64, 2))
    else:
        angle = _heading(-toward) + rng.uniform(-0.6, 0.6, 64)
        xy = focus[:2] + rng.uniform(0.8, 1.5, 64)[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1)
    inside = np.all((xy >= 0.3) & (xy <= np.array([W, D]) - 0.3), axis=1)
    clear = inside & ~Footprints.of(scene).inside(xy, 0.15).any(1)
    good = clear if clear.any() else inside
    dist = np.linalg.norm(xy - focus[:2], axis=1)
    score = np.abs(dist - 1.15) + np.where(good, 0.0, np.inf)
    pick = xy[int(np.argmin(score))] if good.any() else np.clip(xy[0], 0.3, np.array([W, D]) - 0.3)
    height = rng.uniform(1.25, 1.5)
    horizontal = max(np.linalg.norm(focus[:2] - pick), 0.1)
    pitch = np.clip(np.arctan2(height - work_surface_z(scene), horizontal), *np.radians([25, 45]))
    return np.array([*pick, height]), _heading(focus[:2] - pick) + rng.normal(0, 0.05), float(pitch)


def _approach(s: Script, pre: np.ndarray, yaw: float, pitch: float, rng: np.random.Generator) -> None:
    """Move the grasp point to ``pre`` on a gently curved path, turning and tilting on the way."""
    here = s.last
    cam = grasp_to_camera(pre, yaw, pitch, here[5], s.grabber)
    chord = cam - here[:3]
    side = np.array([-chord[1], chord[0], 0.0]) / max(np.linalg.norm(chord[:2]), 1e-9)
    via = (here[:3] + cam) / 2 + side * rng.normal(0, 0.05) + (0, 0, rng.normal(0, 0.02))
    dt = np.linalg.norm(chord) / rng.uniform(0.5, 0.8) / 2 + 0.2
    turn = wrap_angle(yaw - here[3])
    s.key(dt, pos=via, yaw=here[3] + turn / 2, pitch=(here[4] + pitch) / 2, env=(0.6, 0, 0), stop=False)
    s.key_grasp(dt, pre, yaw, pitch, env=(0.4, 0, 0))


def _fit(s: Script, seconds: float) -> tuple[Script, float]:
    """Play a demonstration longer than ``seconds`` faster, at most twice as fast."""
    if s.now > seconds:
        s.retime(max(seconds / s.now, 0.5))
    return s, s.now


def _retreat(s: Script, grasp: np.ndarray, yaw: float, pitch: float, rng: np.random.Generator) -> None:
    s.phase("retreat")
    back = grasp - rng.uniform(0.1, 0.2) * _unit(yaw) + (0, 0, rng.uniform(0.1, 0.15))
    s.key_grasp(rng.uniform(0.6, 0.8), back, yaw, pitch - np.radians(5), env=(0.5, 0, 0))
    s.hold(0.2)


def push_script(scene: Scene, *, seconds: float, rng: np.random.Generator) -> tuple[Script, float]:
    """Come in behind objects[0], lower to its height, push it straight onto the target, back off."""
    if not scene.objects or scene.target is None:
        raise ValueError(f"push needs scene.objects[0] and scene.target; scene {scene.env!r} has "
                         f"{len(scene.objects)} objects and target {scene.target!r}")
    obj = scene.objects[0]
    p0 = obj.position
    goal = np.array([scene.target.position[0], scene.target.position[1], p0[2]])  # slides, stays on surface
    length = float(np.linalg.norm(goal - p0))
    if length < 0.02:
        raise ValueError(f"objects[0] already sits on the target ({length:.3f} m away); nothing to push")
    d = (goal - p0) / length
    yaw, pitch, gap = _heading(d), np.radians(rng.uniform(32, 45)), reach_along(obj, d[:2]) + 0.01
    s = Script(scene.grabber)
    cam, yaw0, pitch0 = _start(scene, p0, d[:2], rng)
    s.start(cam, yaw0, pitch0, rng.normal(0, 0.03), env=(0.5, 0, 0), grip=0.0)
    s.phase("approach")
    s.hold(rng.uniform(0.2, 0.4))
    contact, end = p0 - gap * d, goal - gap * d  # grasp point touching the object's back
    _approach(s, contact - PRE * d + (0, 0, 0.08), yaw, pitch, rng)
    s.key_grasp(rng.uniform(0.4, 0.6), contact, yaw, pitch, env=STILL)
    s.phase("push")
    t0, dt = s.now, length / rng.uniform(0.2, 0.35) + 0.3
    v_mid = np.concatenate([1.875 * (end - contact) / dt, np.zeros(3)])  # minimum-jerk midpoint speed
    s.key_grasp(dt / 2, (contact + end) / 2, yaw, pitch, env=(0.3, 0, 0), vel=v_mid)
    s.key_grasp(dt / 2, end, yaw, pitch, env=STILL)
    s.events.append(Push(t0, s.now, 0, tuple(goal)))
    s.phase("pause")
    s.hold(rng.uniform(0.15, 0.3), env=(0.4, 0, 0))
    _retreat(s, end, yaw, pitch, rng)
    return _fit(s, seconds)


def stack_script(scene: Scene, *, seconds: float, rng: np.random.Generator) -> tuple[Script, float]:
    """Grasp objects[0] (nearer), lift, carry above objects[1], set it on top, let go, back off."""
    if len(scene.objects) < 2:
        raise ValueError(f"stack needs two scene.objects; scene {scene.env!r} has {len(scene.objects)}")
    a, b = scene.objects[:2]
    pa, pb = a.position, b.position
    place = np.array([pb[0], pb[1], pb[2] + half_height(b) + half_height(a)])  # resting on b's top
    cam, yaw0, pitch0 = _start(scene, pa, pb[:2] - pa[:2], rng)
    pitch = np.radians(rng.uniform(35, 45))
    s = Script(scene.grabber)
    s.start(cam, yaw0, pitch0, rng.normal(0, 0.03), env=(0.5, 0, 0), grip=rng.uniform(0.2, 0.5))
    yaw_a = _heading(pa[:2] - cam[:2]) + rng.normal(0, 0.05)
    s.phase("approach")
    s.hold(rng.uniform(0.2, 0.4))
    s.grip(1.0, 0.6)
    _approach(s, pa - PRE * _unit(yaw_a) + (0, 0, 0.05), yaw_a, pitch, rng)
    s.key_grasp(rng.uniform(0.4, 0.6), pa, yaw_a, pitch, env=(0.3, 0, 0))
    s.phase("grasp")
    side = _unit(yaw_a + np.pi / 2)[:2]
    s.grip(min(1.0, 2 * reach_along(a, side) / scene.grabber.max_gap), 0.35)  # fingers on its sides
    s.hold(0.4, env=STILL)
    s.events.append(Grasp(s.now, 0))
    lifted = np.array([pa[0], pa[1], max(place[2] + rng.uniform(0.06, 0.1), pa[2] + 0.08)])
    s.phase("lift")
    s.key_grasp(rng.uniform(0.5, 0.7), lifted, yaw_a, pitch, env=(0.4, 0, 0))
    yaw_b = _heading(pb[:2] - s.last[:2]) + rng.normal(0, 0.05)
    above = np.array([pb[0], pb[1], lifted[2]])
    s.phase("carry")
    s.key_grasp(np.linalg.norm(above - lifted) / rng.uniform(0.35, 0.5) + 0.3, above, yaw_b, pitch,
                env=(0.4, 0, 0))
    s.phase("place")
    s.key_grasp(rng.uniform(0.5, 0.7), place, yaw_b, pitch, env=STILL)
    s.events.append(Release(s.now, 0, float(place[2])))
    s.grip(1.0, 0.4)
    s.hold(0.35, env=(0.4, 0, 0))
    _retreat(s, place, yaw_b, pitch, rng)
    return _fit(s, seconds)
