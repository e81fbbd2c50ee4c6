"""The scene as a walker sees it, and the *play* generator: undirected play in a room.

Layout helpers (:class:`Footprints`, :func:`support_surfaces`, :func:`work_surface_z`,
:func:`half_height`, :func:`reach_along`) are shared with the task demonstrations
in ``tasks``; :func:`play_script` plans walking, turning, looking, pausing, shaking
and picking things up and putting them elsewhere, as a :class:`~playful.synth.trajectory.Script`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from playful.geometry import wrap_angle
from playful.synth.scene import Primitive, Scene
from playful.synth.trajectory import (
    STILL,
    Grasp,
    Release,
    Script,
    camera_rotation,
    grasp_to_camera,
    rot_z,
)

# The scene as a walker sees it.
FLAT = 0.05  # furniture lower than this (rugs) is walked over
LOW = 1.1  # tops up to this height are tables: things go on them and carrying clears them
BODY = 0.3  # the camera keeps this far from furniture; taller pieces get REACH more
REACH = 0.4  # the grasp point hangs up to this far ahead of the camera
ROOM = 0.45  # camera centre to the walls, so the grasp point stays inside


def half_height(obj: Primitive) -> float:
    """Half the vertical extent (things only ever turn about world z)."""
    return float({"box": obj.size[2], "cylinder": obj.size[2], "sphere": obj.size[0], "disk": 0.0}[obj.shape])


def reach_along(obj: Primitive, direction, pose: np.ndarray | None = None) -> float:
    """Centre-to-edge distance of the footprint along unit xy ``direction`` (pose default: obj's)."""
    if obj.shape != "box":
        return float(obj.size[0])
    R = (obj.pose_matrix if pose is None else pose)[:2, :2]
    local = R.T @ np.asarray(direction, float)
    return float(abs(local[0]) * obj.size[0] + abs(local[1]) * obj.size[1])


def work_surface_z(scene: Scene) -> float:
    """Height of the task surface: ``scene.work_surface_z`` if set, else under objects[0]."""
    z = getattr(scene, "work_surface_z", None)
    if z is not None:
        return float(z)
    return float(scene.objects[0].position[2] - half_height(scene.objects[0]))


@dataclass(frozen=True)
class Footprints:
    """Rotated rectangles with a height: furniture from above (round pieces by their bounding
    square, ``top`` its top) or the surfaces things rest on."""

    centre: np.ndarray  # (F, 2)
    axes: np.ndarray  # (F, 2, 2) rows: the piece's local x and y axes in world xy
    half: np.ndarray  # (F, 2) half extents
    top: np.ndarray  # (F,) height of the top surface
    bottom: np.ndarray  # (F,) height of the underside (a surface's bottom is its top)

    @classmethod
    def of(cls, scene: Scene) -> "Footprints":
        rows = []
        for f in scene.furniture:
            top = f.position[2] + half_height(f)
            if top >= FLAT:
                box = f.shape == "box"
                rows.append((f.position[:2], f.pose_matrix[:2, :2].T if box else np.eye(2),
                             f.size[:2] if box else (f.size[0], f.size[0]), top, top - 2 * half_height(f)))
        if not rows:
            return cls(np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
        return cls(*(np.array(column, float) for column in zip(*rows)))

    def inside(self, pts, margin: float, tall_margin: float | None = None) -> np.ndarray:
        """(P, F) whether each xy point is within each footprint grown by the margin."""
        pts = np.atleast_2d(pts)
        dx, dy = pts[:, 0, None] - self.centre[:, 0], pts[:, 1, None] - self.centre[:, 1]  # (P, F)
        m = np.where(self.top > LOW, margin if tall_margin is None else tall_margin, margin)
        return ((np.abs(dx * self.axes[:, 0, 0] + dy * self.axes[:, 0, 1]) <= self.half[:, 0] + m)
                & (np.abs(dx * self.axes[:, 1, 0] + dy * self.axes[:, 1, 1]) <= self.half[:, 1] + m))


def support_surfaces(scene: Scene, fp: Footprints) -> Footprints:
    """Rectangles things can rest on: ``scene.support_surfaces`` (else table tops), and the floor."""
    W, D = scene.room[:2]
    rects = np.asarray(getattr(scene, "support_surfaces", ()) or (), dtype=np.float64).reshape(-1, 5)
    if not len(rects):
        tables = (fp.top >= 0.3) & (fp.top <= LOW)
        c, h = fp.centre[tables], fp.half[tables]  # axis-aligned stand-ins for rotated tops: shrink
        shrink = np.abs(fp.axes[tables, 0, 1])[:, None] * h.max(1, keepdims=True)
        rects = np.concatenate([c - h + shrink, c + h - shrink, fp.top[tables, None]], 1)
    if not (rects[:, 4] < FLAT).any():  # people put things on the floor too
        rects = np.concatenate([rects, [[0.5, 0.5, W - 0.5, D - 0.5, 0.0]]])
    lo, hi = np.minimum(rects[:, :2], rects[:, 2:4]), np.maximum(rects[:, :2], rects[:, 2:4])
    return Footprints((lo + hi) / 2, np.tile(np.eye(2), (len(rects), 1, 1)), np.maximum(hi - lo, 0) / 2,
                      rects[:, 4], rects[:, 4])


def _heading(v) -> float:
    return float(np.arctan2(v[1], v[0]))


# The play generator.
@dataclass
class _Play:
    """Plans play segment by segment and remembers where each object rests now."""

    scene: Scene
    rng: np.random.Generator
    script: Script
    fp: Footprints
    surfaces: Footprints  # where things may be put down; ``top`` is the height
    rest: list[np.ndarray]  # (4, 4) pose of each object while not held
    height: float  # walking camera height, m
    pitch: float  # walking pitch, rad
    margin: float  # camera centre to walls, m
    yaw_grasp: float = 0.0

    @classmethod
    def begin(cls, scene: Scene, rng: np.random.Generator) -> "_Play":
        W, D = scene.room[:2]
        fp = Footprints.of(scene)
        play = cls(scene, rng, Script(scene.grabber), fp, support_surfaces(scene, fp),
                   list(scene.initial_object_poses().copy()), rng.uniform(1.25, 1.5),
                   np.radians(rng.uniform(22, 35)), min(ROOM, 0.3 * min(W, D)))
        starts = play.sample_free(64)
        xy = starts[play.most_open(starts)] if len(starts) else np.array([W / 2, D / 2])
        play.script.start((*xy, play.height), rng.uniform(-np.pi, np.pi), play.pitch, rng.normal(0, 0.02))
        return play

    def run(self, seconds: float) -> None:
        # Choice weights; an interaction lasts ~15 s, so it still fills ~40 % of the time.
        menu = {"walk": 3.0, "turn": 1.0, "look": 1.2, "pause": 1.5, "jerk": 1.0,
                "interact": 1.0 if self.rest else 0.0}
        p = np.array(list(menu.values())) / sum(menu.values())
        while self.script.now < seconds:
            if not getattr(self, list(menu)[self.rng.choice(len(menu), p=p)])():
                self.pause()

    def free(self, pts, margin: float = BODY) -> np.ndarray:
        pts, (W, D), m = np.atleast_2d(pts), self.scene.room[:2], self.margin
        ok = (pts[:, 0] >= m) & (pts[:, 0] <= W - m) & (pts[:, 1] >= m) & (pts[:, 1] <= D - m)
        return ok & ~self.fp.inside(pts, margin, margin + REACH).any(1)

    def most_open(self, pts: np.ndarray) -> int:
        """Index of the one of the first 8 points that sees the most others: not a pocket behind the sofa."""
        s = np.linspace(0, 1, 24)[None, None, :, None]
        legs = pts[:8, None, None] + s * (pts[None, :, None] - pts[:8, None, None])  # (8, P, 24, 2)
        seen = self.free(legs.reshape(-1, 2)).reshape(legs.shape[:3]).all(2).sum(1)
        return int(np.argmax(seen))

    def sample_free(self, n: int) -> np.ndarray:
        (W, D), m = self.scene.room[:2], self.margin
        pts = self.rng.uniform((m, m), (W - m, D - m), (n, 2))
        return pts[self.free(pts)]

    def route(self, a, b) -> list[np.ndarray] | None:
        """A collision-free polyline a -> b: straight, else the shortest via one free point."""
        s = np.linspace(0, 1, max(2, int(np.linalg.norm(b - a) / 0.05) + 1))[:, None]
        if self.free(a + s * (b - a)).all():
            return [np.asarray(a), np.asarray(b)]
        vias = np.concatenate([[a], self.sample_free(40)])  # via a itself means straight
        s = np.linspace(0, 1, 96)[None, :, None]
        legs = np.concatenate([a + s * (vias[:, None] - a), vias[:, None] + s * (b - vias[:, None])], 1)
        ok = self.free(legs.reshape(-1, 2)).reshape(len(vias), -1).all(1)
        if not ok.any():
            return None
        length = np.linalg.norm(vias - a, axis=1) + np.linalg.norm(b - vias, axis=1)
        i = int(np.argmin(np.where(ok, length, np.inf)))
        return [np.asarray(a), np.asarray(b)] if i == 0 else [np.asarray(a), vias[i], np.asarray(b)]

    def reach(self, point, origin) -> tuple[float, np.ndarray, float] | None:
        """(yaw, standpoint, pitch) to take ``point`` with the grasp point, facing it from about ``origin``.

        Low things are looked at steeply, high shelves almost level; out of a person's reach: None.
        """
        pitch = np.radians(np.clip(np.interp(point[2], [0.0, 0.8, 1.5], [48, 40, 20]) + self.rng.uniform(-3, 3),
                                   20, 50))
        base, backs = _heading(np.asarray(point)[:2] - origin), np.arange(0.0, 1.01, 0.1)[:, None]
        (W, D), m = self.scene.room[:2], 0.6 * self.margin
        for off in (0.0, 0.5, -0.5, 1.0, -1.0, 1.6, -1.6, 2.3, -2.3, np.pi):
            cam = grasp_to_camera(point, base + off, pitch, 0.0, self.scene.grabber)
            if not (m <= cam[0] <= W - m and m <= cam[1] <= D - m and 0.35 <= cam[2] <= 1.7):
                continue
            stands = cam[:2] - backs * np.array([np.cos(base + off), np.sin(base + off)])
            ok = self.free(stands)
            if ok.any():
                return base + off, stands[int(np.argmax(ok))], float(pitch)
        return None

    def spot(self, k: int, origin) -> tuple[np.ndarray, float, np.ndarray, float] | None:
        """A free resting place (centre, yaw, standpoint, pitch) for object k, on a top more often than the floor."""
        obj, fp, sf = self.scene.objects[k], self.fp, self.surfaces
        r, hh = math.hypot(*obj.size[:2]), half_height(obj)
        others = np.array([p[:3, 3] for j, p in enumerate(self.rest) if j != k]).reshape(-1, 3)
        fits = np.flatnonzero(sf.half.min(1) > r + 0.05)
        if not fits.size:
            return None
        weight = np.where(sf.top[fits] > FLAT, 3.0, 1.0)
        for i in self.rng.choice(fits, size=25, p=weight / weight.sum()):
            xy = sf.centre[i] + sf.axes[i].T @ (self.rng.uniform(-1, 1, 2) * (sf.half[i] - r - 0.03))
            z = sf.top[i]  # blocked by any piece reaching into the space the object will take
            under = (fp.inside(xy, r + 0.05)[0] & (fp.top > z + 0.01) & (fp.bottom < z + 2 * hh + 0.1)).any()
            if under or (np.linalg.norm(others[:, :2] - xy, axis=1) < 2 * r + 0.05).any():
                continue
            centre = np.array([*xy, z + hh])
            how = self.reach(centre, origin)
            if how is not None:
                return (centre, *how)
        return None

    def walk_pitch(self, spread: float) -> float:
        """The walker's usual pitch, varied a little, within 21-40 degrees."""
        return float(np.clip(self.pitch + self.rng.normal(0, spread), *np.radians([21, 40])))

    def face(self, yaw: float, pitch: float | None = None) -> None:
        turn = abs(wrap_angle(yaw - self.script.last[3]))
        if turn > 0.3:
            self.script.phase("turn")
            self.script.key(1.875 * turn / self.rng.uniform(1.5, 3.0), yaw=yaw, pitch=pitch, env=(1, 0, 0))

    def rounded(self, path: list[np.ndarray]) -> list[np.ndarray]:
        """The polyline with each corner cut by a short arc where that stays free (people cut corners)."""
        out = [path[0]]
        for a, v, b in zip(path[:-2], path[1:-1], path[2:]):
            r = min(0.35, np.linalg.norm(v - a) / 3, np.linalg.norm(b - v) / 3)
            p_in = v + r * (a - v) / np.linalg.norm(a - v)
            p_out = v + r * (b - v) / np.linalg.norm(b - v)
            arc = [p_in, 0.25 * p_in + 0.5 * v + 0.25 * p_out, p_out]
            out += arc if self.free(np.array(arc)).all() else [v]
        return out + [path[-1]]

    def follow(self, path: list[np.ndarray], z: float, label: str) -> None:
        """Walk a polyline at about constant speed, looking ahead, with gait bob."""
        path = self.rounded(path)
        pts = [path[0]]
        for a, b in zip(path[:-1], path[1:]):  # pieces of at most 0.8 m
            n = max(1, int(np.ceil(np.linalg.norm(b - a) / 0.8)))
            pts += [a + (b - a) * (i / n) for i in range(1, n + 1)]
        if abs(z - self.script.last[2]) > 0.1:  # stand up (or crouch) before walking off
            self.script.key(abs(z - self.script.last[2]) / self.rng.uniform(0.35, 0.5) + 0.3,
                            pos=(*pts[0], z), pitch=self.pitch)
        self.face(_heading(pts[1] - pts[0]))
        self.script.phase(label)
        speed, n = self.rng.uniform(0.7, 1.2), len(pts)
        for i in range(1, n):
            end = i == n - 1
            ramp = 1.8 if i == 1 or end else 1.0  # speeding up and slowing down take longer
            self.script.key(max(0.4, np.linalg.norm(pts[i] - pts[i - 1]) / speed * ramp), pos=(*pts[i], z),
                            yaw=_heading(pts[min(i + 1, n - 1)] - pts[i - 1]) + self.rng.normal(0, 0.05),
                            pitch=self.walk_pitch(0.03), env=(1, 0 if end else 1, 0), stop=end)

    def go(self, dest, z: float, label: str = "walk") -> bool:
        here = self.script.last[:2]
        if np.linalg.norm(dest - here) < 0.05:
            return True
        path = self.route(here, dest)
        if path is not None:
            self.follow(path, z, label)
        return path is not None

    def walk(self) -> bool:
        here = self.script.last[:2]
        dests = self.sample_free(12)
        for dest in dests[np.linalg.norm(dests - here, axis=1) > 1.0][:4]:
            if self.go(dest, self.height):
                return True
        return False

    def turn(self) -> bool:
        yaw = self.script.last[3] + self.rng.choice([-1, 1]) * self.rng.uniform(0.6, 2.6)
        self.face(yaw, pitch=self.walk_pitch(0.06))
        return True

    def look(self) -> bool:
        things = [p[:3, 3] for p in self.rest] + [np.mean(m.corners, 0) for m in self.scene.markers]
        things += [np.array([*c, t]) for c, t in zip(self.fp.centre, self.fp.top)]
        if not things:
            return False
        d = things[self.rng.integers(len(things))] - self.script.last[:3]
        yaw, pitch = _heading(d), np.clip(np.arctan2(-d[2], np.hypot(d[0], d[1])), *np.radians([17, 50]))
        self.script.phase("look")
        turn = abs(wrap_angle(yaw - self.script.last[3]))
        self.script.key(max(0.4, 1.875 * turn / self.rng.uniform(1.5, 3.0)), yaw=yaw, pitch=pitch)
        self.script.hold(self.rng.uniform(0.8, 2.2))
        self.script.key(0.6, pitch=self.pitch)
        return True

    def pause(self) -> bool:
        """Stand nearly still (hand tremor only), sometimes squeezing the grabber."""
        self.script.phase("pause")
        t = self.rng.uniform(0.8, 3.0)
        if self.rng.random() < 0.3:
            self.script.grip(self.rng.uniform(0.0, 0.4), 0.3)
            self.script.hold(t / 2, env=(1, 0, 0))
            self.script.grip(1.0, 0.3)
        self.script.hold(t / 2, env=(1, 0, 0))
        return True

    def jerk(self) -> bool:
        self.script.phase("jerk")
        self.script.key(0.12, env=(1, 0, 1))
        self.script.hold(self.rng.uniform(0.3, 0.8), env=(1, 0, 1))
        self.script.key(0.15, env=(1, 0, 0))
        return True

    def interact(self) -> bool:
        """Walk to an object, grab it (or miss), carry it and place or drop it elsewhere."""
        here = self.script.last[:2]
        for k in self.rng.permutation(len(self.rest))[:3]:
            grab = self.reach(self.rest[k][:3, 3], here)
            put = None if grab is None else self.spot(k, grab[1])
            carry = None if put is None else self.route(grab[1], put[2])
            if carry is None or not self.go(grab[1], self.height):
                continue
            if self.take(k, grab, miss=self.rng.random() < 0.1):
                self.put(k, put, carry, drop=self.rng.random() < 0.3)
            return True
        return False

    def leg(self, cam, yaw: float | None = None, pitch: float | None = None) -> float:
        """Seconds for a deliberate move to camera centre ``cam`` (or, with yaw/pitch, grasp point)."""
        if yaw is not None:
            cam = grasp_to_camera(cam, yaw, pitch, self.script.last[5], self.scene.grabber)
        return float(np.linalg.norm(np.asarray(cam) - self.script.last[:3]) / self.rng.uniform(0.35, 0.6) + 0.4)

    def take(self, k: int, grab: tuple[float, np.ndarray, float], miss: bool) -> bool:
        s, (yaw, stand, pitch), p = self.script, grab, self.rest[k][:3, 3].copy()
        u = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        self.face(yaw)
        s.phase("approach")
        s.grip(1.0, 0.4)
        pre = p - 0.12 * u + (0, 0, 0.05)
        s.key_grasp(self.leg(pre, yaw, pitch), pre, yaw, pitch, env=(0.6, 0, 0))
        s.key_grasp(self.rng.uniform(0.5, 0.8), p - 0.06 * u if miss else p, yaw, pitch, env=(0.3, 0, 0))
        s.phase("grasp")
        side = np.array([-u[1], u[0]])
        s.grip(0.0 if miss else min(1.0, 2 * reach_along(self.scene.objects[k], side, self.rest[k])
                                    / self.scene.grabber.max_gap), 0.35)
        s.hold(0.4, env=STILL)
        if miss:  # the fingers close on air: open again and step back
            s.grip(1.0, 0.3)
            s.phase("retreat")
            s.key(self.leg((*stand, self.height)), pos=(*stand, self.height), pitch=self.pitch, env=(1, 0, 0))
            return False
        s.events.append(Grasp(s.now, int(k)))
        self.yaw_grasp = s.last[3]
        lifted = np.array([p[0], p[1], max(self.carry_z(k), p[2] + 0.04)])  # off a high shelf: just lift
        s.phase("lift")
        s.key_grasp(self.leg(lifted, yaw, pitch), lifted, yaw, pitch, env=(0.5, 0, 0))
        s.phase("carry")
        back = (*stand, self.camera_z(self.carry_z(k)))
        s.key(self.leg(back), pos=back, pitch=self.pitch, env=(1, 0, 0))
        return True

    def carry_z(self, k: int) -> float:
        """Grasp height that carries object k clear above every table top."""
        tops = np.concatenate([self.fp.top, self.surfaces.top])
        return float(tops[tops <= LOW].max(initial=0.0)) + half_height(self.scene.objects[k]) + 0.1

    def camera_z(self, grasp_z: float) -> float:
        drop = (camera_rotation(0.0, self.pitch, 0.0) @ np.asarray(self.scene.grabber.grasp_point))[2]
        return float(np.clip(grasp_z - drop, 0.5, 1.75))

    def put(self, k: int, put, carry: list[np.ndarray], drop: bool) -> None:
        s, (centre, yaw, stand, pitch) = self.script, put
        self.follow(carry, s.last[2], "carry")
        self.face(yaw)
        s.phase("carry")
        above = np.array([centre[0], centre[1], max(self.carry_z(k), centre[2] + 0.04)])
        s.key_grasp(self.leg(above, yaw, pitch), above, yaw, pitch, env=(0.5, 0, 0))
        s.phase("drop" if drop else "place")
        low = centre + (0, 0, min(self.rng.uniform(0.1, 0.3), above[2] - centre[2])) if drop else centre
        s.key_grasp(self.leg(low, yaw, pitch) + (0.0 if drop else 0.2), low, yaw, pitch, env=STILL)
        s.events.append(Release(s.now, int(k), float(centre[2])))
        s.grip(1.0, 0.2 if drop else 0.4)
        s.hold(0.4, env=(0.5, 0, 0))
        self.rest[k][:3, :3] = rot_z(np.float64(s.last[3] - self.yaw_grasp)) @ self.rest[k][:3, :3]
        self.rest[k][:3, 3] = centre
        s.phase("retreat")
        s.key(self.leg((*stand, self.height)), pos=(*stand, self.height), pitch=self.pitch, env=(1, 0, 0))


def play_script(scene: Scene, *, seconds: float, rng: np.random.Generator) -> tuple[Script, float]:
    """Undirected play for ``seconds``: walking, turning, looking, pausing, shaking, grabbing."""
    play = _Play.begin(scene, rng)
    play.run(seconds)
    return play.script, float(seconds)
