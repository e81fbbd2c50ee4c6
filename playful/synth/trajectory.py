"""Continuous-time camera motion and object carrying: keyframes to sampled episodes.

A motion generator (``play.play_script``, ``tasks.push_script``, ...) appends
keyframes (camera position, yaw/pitch/roll, noise envelopes), gripper keys,
object events and phase labels to a :class:`Script`. :func:`realise` turns the
script into a :class:`Trajectory` (piecewise quintic, C2, plus enveloped
sinusoidal tremor / gait bob / shake, all with analytic derivatives) and samples
an :class:`Episode` from the same functions: video frames at i / fps, the IMU at
k / imu_rate.

Orientation: ``R_wc = Rz(yaw) @ R_LEVEL @ Rx(-pitch) @ Rz(roll)``; yaw 0 looks
along world +x, pitch > 0 looks down, roll turns about the optical axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Union

import numpy as np

from playful.geometry import wrap_angle
from playful.synth import imu
from playful.synth.scene import Grabber, Scene

R_LEVEL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns: camera x, y, z
TREMOR, BOB, SHAKE = 0, 1, 2  # noise kinds; their envelopes are track channels 6, 7, 8
STILL = (0.0, 0.0, 0.0)  # envelopes at contact keys: the pose there is exactly the keyed one
PHASES = ("walk", "turn", "look", "pause", "jerk", "approach", "grasp", "lift", "carry",
          "place", "drop", "push", "retreat")
_HERMITE = np.array([  # quintic Hermite basis, zero end accelerations; rows p0, p1, h v0, h v1
    [1, 0, 0, -10, 15, -6], [0, 0, 0, 10, -15, 6], [0, 1, 0, -6, 8, -3], [0, 0, 0, -4, 7, -3]], float)


@dataclass(frozen=True)
class Episode:
    """Ground truth of one recording: video-rate poses and gripper, IMU-rate signals."""

    fps: float
    times: np.ndarray  # (N,) float64 s, i / fps
    T_wc: np.ndarray  # (N, 4, 4) camera-to-world, OpenCV camera axes, world z up
    object_poses: np.ndarray  # (N, K, 4, 4) object-to-world of scene.objects
    gripper: np.ndarray  # (N,) finger opening 0 closed .. 1 open
    imu_times: np.ndarray  # (M,) float64 s, k / imu_rate over [0, duration)
    gyro: np.ndarray  # (M, 3) rad/s, body angular velocity in camera axes
    accel: np.ndarray  # (M, 3) m/s^2, specific force R_wc^T (a - g) in camera axes
    phases: tuple[tuple[float, str], ...]  # (start time s, label), increasing

    @property
    def duration(self) -> float:
        return len(self.times) / self.fps

    def phase_labels(self) -> np.ndarray:
        """(N,) the phase label of every frame."""
        starts = np.array([t for t, _ in self.phases])
        idx = np.clip(np.searchsorted(starts, self.times, side="right") - 1, 0, len(starts) - 1)
        return np.array([label for _, label in self.phases])[idx]


# Smooth functions of time, and the script that keys them.
@dataclass(frozen=True)
class QuinticTrack:
    """Piecewise quintic through keys with given velocities and zero key accelerations.

    C2 everywhere; a segment between two stops is the minimum-jerk profile of human
    reaching (Flash & Hogan 1985). Constant before the first and after the last key.
    """

    knots: np.ndarray  # (S + 1,) strictly increasing times, s
    coeffs: np.ndarray  # (6, S, D) coefficients of u^j, u = (t - knots[s]) / h[s]

    @classmethod
    def through(cls, times, values, velocities) -> "QuinticTrack":
        t, p, v = (np.asarray(a, dtype=np.float64) for a in (times, values, velocities))
        if len(t) == 1:
            t, p, v = np.array([t[0], t[0] + 1.0]), np.repeat(p, 2, 0), np.zeros((2, p.shape[1]))
        if np.any(np.diff(t) <= 0):
            raise ValueError("key times must increase strictly")
        h = np.diff(t)[:, None]
        parts = np.stack([p[:-1], p[1:], h * v[:-1], h * v[1:]])  # (4, S, D)
        return cls(t, np.einsum("kj,ksd->jsd", _HERMITE, parts))

    def __call__(self, t: np.ndarray, order: int = 0) -> np.ndarray:
        """(M, D) values (order 0) or time derivatives of the given order at times t."""
        return self.derivatives(t, order)[order]

    def derivatives(self, t: np.ndarray, upto: int) -> list[np.ndarray]:
        """[(M, D) value, 1st derivative, ...] up to order ``upto``, from one lookup."""
        t = np.asarray(t, dtype=np.float64)
        h = np.diff(self.knots)
        seg = np.clip(np.searchsorted(self.knots, t, side="right") - 1, 0, len(h) - 1)
        u = np.clip((t - self.knots[seg]) / h[seg], 0.0, 1.0)[:, None]
        c = self.coeffs[:, seg]  # (6, M, D)
        outside = (t < self.knots[0]) | (t > self.knots[-1])
        out = []
        for order in range(upto + 1):
            acc = math.perm(5, order) * c[5]
            for j in range(4, order - 1, -1):  # Horner on the order-th derivative polynomial
                acc *= u
                acc += math.perm(j, order) * c[j]
            acc /= h[seg][:, None] ** order
            if order:
                acc[outside] = 0.0
            out.append(acc)
        return out


@dataclass(frozen=True)
class Wobble:
    """Sums of sinusoids per noise kind (tremor, bob, shake) and motion channel (x..roll)."""

    freq: np.ndarray  # (3, 6, J) Hz
    amp: np.ndarray  # (3, 6, J) metres or radians at envelope 1
    phase: np.ndarray  # (3, 6, J) radians

    def __call__(self, t: np.ndarray, kind: int) -> list[np.ndarray]:
        """Value, first and second time derivative of one kind's wobble, each (M, 6)."""
        w, amp, phase = 2 * np.pi * self.freq[kind], self.amp[kind], self.phase[kind]
        out = [np.empty((t.size, 6)) for _ in range(3)]
        for lo in range(0, t.size, 16384):  # chunks keep the (M, 6, J) temporaries small
            arg = t[lo:lo + 16384, None, None] * w + phase
            s, c = np.sin(arg), np.cos(arg)
            out[0][lo:lo + 16384] = np.einsum("mcj,cj->mc", s, amp)
            out[1][lo:lo + 16384] = np.einsum("mcj,cj->mc", c, amp * w)
            out[2][lo:lo + 16384] = np.einsum("mcj,cj->mc", s, -amp * w * w)
        return out


def random_wobble(rng: np.random.Generator) -> Wobble:
    """Per-recording noise: hand sway + physiological tremor, one gait rhythm, fast shakes."""
    freq, amp = np.zeros((3, 6, 4)), np.zeros((3, 6, 4))
    lo, hi = np.array([0.15, 0.5, 1.2, 6.0]), np.array([0.5, 1.2, 3.0, 10.0])
    freq[TREMOR] = rng.uniform(lo, hi, (6, 4))
    amp[TREMOR, :3] = np.array([2.5e-3, 1.2e-3, 0.5e-3, 0.12e-3]) * rng.uniform(0.6, 1.4, (3, 4))
    amp[TREMOR, 3:] = np.radians([0.35, 0.15, 0.06, 0.02]) * rng.uniform(0.6, 1.4, (3, 4))
    step = rng.uniform(1.6, 2.1)  # Hz; height and pitch bob once per step, sway once per stride
    freq[BOB, :, 0] = step * np.array([0.5, 0.5, 1.0, 0.5, 1.0, 0.5])
    freq[BOB, :, 1] = 2 * freq[BOB, :, 0]
    amp[BOB, :, 0] = [6e-3, 6e-3, 12e-3, *np.radians([0.8, 0.6, 1.0])]
    amp[BOB, :, 1] = 0.25 * amp[BOB, :, 0]
    freq[SHAKE] = rng.uniform(3.0, 7.0, (6, 4))
    amp[SHAKE, :3] = 2.5e-3 * rng.uniform(0.5, 1.0, (3, 4))
    amp[SHAKE, 3:] = np.radians(1.5) * rng.uniform(0.5, 1.0, (3, 4))
    return Wobble(freq, amp, rng.uniform(0, 2 * np.pi, (3, 6, 4)))


def rot_z(a: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations by angles ``a`` about the z axis."""
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(a.shape + (3, 3))


def rot_x(a: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations by angles ``a`` about the x axis."""
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([o, z, z, z, c, -s, z, s, c], -1).reshape(a.shape + (3, 3))


def camera_rotation(yaw, pitch, roll) -> np.ndarray:
    """(..., 3, 3) R_wc = Rz(yaw) @ R_LEVEL @ Rx(-pitch) @ Rz(roll)."""
    yaw, pitch, roll = (np.asarray(a, dtype=np.float64) for a in (yaw, pitch, roll))
    return rot_z(yaw) @ R_LEVEL @ rot_x(-pitch) @ rot_z(roll)


def grasp_to_camera(grasp_world, yaw: float, pitch: float, roll: float, grabber: Grabber) -> np.ndarray:
    """(3,) camera centre that puts the grabber's grasp point at ``grasp_world``."""
    return np.asarray(grasp_world, float) - camera_rotation(yaw, pitch, roll) @ np.asarray(grabber.grasp_point)


@dataclass(frozen=True)
class Trajectory:
    """Camera motion as smooth functions of time: keyframe track plus enveloped wobble."""

    track: QuinticTrack  # channels x, y, z, yaw, pitch, roll, then envelopes tremor, bob, shake
    wobble: Wobble

    def states(self, t: np.ndarray, upto: int = 0) -> list[np.ndarray]:
        """[(M, 6) x, y, z, yaw, pitch, roll; its 1st derivative; ...] up to order ``upto`` <= 2."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        key = self.track.derivatives(t, upto)
        out = [k[:, :6].copy() for k in key]
        binom = ((1,), (1, 1), (1, 2, 1))  # Leibniz rule for (envelope * wobble)^(n)
        for kind in (TREMOR, BOB, SHAKE):
            env = [k[:, 6 + kind] for k in key]  # (M,) per order
            on = np.flatnonzero(np.any([e != 0 for e in env], axis=0))  # wobble only where it shows
            if on.size:
                wob = self.wobble(t[on], kind)
                for n in range(upto + 1):
                    out[n][on] += sum(b * env[n - i][on, None] * wob[i] for i, b in enumerate(binom[n]))
        return out

    def rotation(self, t: np.ndarray) -> np.ndarray:
        s = self.states(t)[0]
        return camera_rotation(s[:, 3], s[:, 4], s[:, 5])

    def poses(self, t: np.ndarray) -> np.ndarray:
        """(M, 4, 4) T_wc."""
        s = self.states(t)[0]
        T = np.zeros((len(s), 4, 4))
        T[:, :3, :3], T[:, :3, 3], T[:, 3, 3] = camera_rotation(s[:, 3], s[:, 4], s[:, 5]), s[:, :3], 1.0
        return T

    def imu(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ideal (M, 3) gyro and accel at times t, camera axes (see ``imu``)."""
        s, ds, dds = self.states(t, 2)
        R = camera_rotation(s[:, 3], s[:, 4], s[:, 5])
        return imu.gyro_from_euler(R, s[:, 3:], ds[:, 3:]), imu.specific_force(R, dds[:, :3])


@dataclass(frozen=True)
class Grasp:
    """Object k joins the grasp point at t: fixed world offset, turning with the camera's yaw."""

    t: float
    k: int


@dataclass(frozen=True)
class Release:
    """Object k leaves the grasp at t and settles (falling, if released above) to centre z_rest."""

    t: float
    k: int
    z_rest: float


@dataclass(frozen=True)
class Push:
    """Object k slides along the line to ``end`` while the grasp point pushes it, t .. t_end."""

    t: float
    t_end: float
    k: int
    end: tuple[float, float, float]


Event = Union[Grasp, Release, Push]


@dataclass
class Script:
    """Keyframes that generators append to; :func:`realise` samples them."""

    grabber: Grabber
    times: list[float] = field(default_factory=list)
    states: list[np.ndarray] = field(default_factory=list)  # (9,) x y z yaw pitch roll | envelopes
    vels: list[np.ndarray | None] = field(default_factory=list)  # (6,), None: smooth from neighbours
    grip_keys: list[tuple[float, float]] = field(default_factory=list)
    phases: list[tuple[float, str]] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)

    @property
    def now(self) -> float:
        return self.times[-1]

    @property
    def last(self) -> np.ndarray:
        return self.states[-1].copy()

    def start(self, pos, yaw: float, pitch: float, roll: float = 0.0, env=(1.0, 0, 0), grip: float = 1.0) -> None:
        """Reset to one still key at t = 0."""
        self.times, self.states, self.vels = [0.0], [np.array([*pos, yaw, pitch, roll, *env], float)], [None]
        self.grip_keys = [(0.0, grip)]

    def key(self, dt: float, *, pos=None, yaw=None, pitch=None, roll=None, env=None, vel=None,
            stop: bool = True) -> None:
        """Append a key dt after the last; unnamed channels keep their values; yaw turns the short way."""
        s = self.last
        if pos is not None:
            s[:3] = pos
        if yaw is not None:
            s[3] += wrap_angle(yaw - s[3])
        for i, value in ((4, pitch), (5, roll)):
            s[i] = s[i] if value is None else value
        s[6:] = s[6:] if env is None else env
        self.times.append(self.now + max(dt, 1e-3))
        self.states.append(s)
        self.vels.append(np.asarray(vel, float) if vel is not None else (np.zeros(6) if stop else None))

    def key_grasp(self, dt: float, grasp_world, yaw: float, pitch: float, **kw) -> None:
        """Append a key whose grasp point is at ``grasp_world`` (roll kept unless given)."""
        roll = kw.pop("roll", self.states[-1][5])
        yaw = self.states[-1][3] + wrap_angle(yaw - self.states[-1][3])
        pos = grasp_to_camera(grasp_world, yaw, pitch, roll, self.grabber)
        self.key(dt, pos=pos, yaw=yaw, pitch=pitch, roll=roll, **kw)

    def hold(self, dt: float, env=None) -> None:
        self.key(dt, env=env)

    def grip(self, value: float, dt: float) -> None:
        """Ramp the gripper to ``value`` over dt from now (the script time does not advance)."""
        t0 = max(self.now, self.grip_keys[-1][0])
        if t0 > self.grip_keys[-1][0]:
            self.grip_keys.append((t0, self.grip_keys[-1][1]))
        self.grip_keys.append((t0 + max(dt, 1e-3), float(value)))

    def phase(self, label: str) -> None:
        self.phases.append((self.now, label))

    def retime(self, factor: float) -> None:
        """Scale every time by ``factor`` (< 1 plays faster); explicit velocities scale inversely."""
        self.times = [t * factor for t in self.times]
        self.vels = [None if v is None else v / factor for v in self.vels]
        self.grip_keys = [(t * factor, g) for t, g in self.grip_keys]
        self.phases = [(t * factor, p) for t, p in self.phases]
        self.events = [type(e)(**{k: (v * factor if k in ("t", "t_end") else v)
                                  for k, v in e.__dict__.items()}) for e in self.events]

    def trajectory(self, wobble: Wobble) -> Trajectory:
        t, s = np.array(self.times), np.stack(self.states)
        v = np.zeros_like(s)  # envelopes always have zero key velocity, so they never overshoot
        for i, vi in enumerate(self.vels[:-1]):  # the last key always stops
            if vi is not None:
                v[i, :6] = vi
            elif 0 < i:  # Catmull-Rom: the neighbours' chord
                v[i, :6] = (s[i + 1, :6] - s[i - 1, :6]) / (t[i + 1] - t[i - 1])
        return Trajectory(QuinticTrack.through(t, s, v), wobble)

    def gripper_track(self) -> QuinticTrack:
        g = np.array(self.grip_keys)
        return QuinticTrack.through(g[:, 0], g[:, 1:], np.zeros((len(g), 1)))


def _fall(z0: float, z_rest: float, dt: np.ndarray) -> np.ndarray:
    return np.maximum(z_rest, z0 - 0.5 * imu.GRAVITY * dt ** 2)


def object_poses(scene: Scene, events: list[Event], traj: Trajectory, times: np.ndarray) -> np.ndarray:
    """(N, K, 4, 4) object poses at ``times``: at rest, carried, falling or pushed, per events."""
    init = scene.initial_object_poses()
    out = np.repeat(init[None], len(times), axis=0)
    g = np.asarray(scene.grabber.grasp_point, float)
    state = traj.states(times)[0]  # (N, 6)
    grasp = state[:, :3] + np.einsum("nij,j->ni", camera_rotation(state[:, 3], state[:, 4], state[:, 5]), g)
    for k in range(len(init)):
        pose, held = init[k].copy(), None
        for ev in sorted((e for e in events if e.k == k), key=lambda e: e.t):
            at = traj.states(np.array([ev.t]))[0][0]
            grasp_at = at[:3] + camera_rotation(at[3], at[4], at[5]) @ g
            sel = times >= ev.t
            if isinstance(ev, Grasp):  # offset fixed in the world; turn with the camera's yaw
                held = (grasp_at - pose[:3, 3], at[3], pose[:3, :3].copy())
                out[sel, k, :3, :3] = rot_z(state[sel, 3] - held[1]) @ held[2]
                out[sel, k, :3, 3] = grasp[sel] - held[0]
            elif isinstance(ev, Release) and held is not None:
                pose[:3, :3] = rot_z(np.float64(at[3] - held[1])) @ held[2]
                pose[:3, 3] = grasp_at - held[0]
                out[sel, k] = pose
                out[sel, k, 2, 3] = _fall(pose[2, 3], ev.z_rest, times[sel] - ev.t)
                pose[2, 3], held = ev.z_rest, None
            elif isinstance(ev, Push):
                start, end = pose[:3, 3].copy(), np.asarray(ev.end, float)
                length = np.linalg.norm(end - start)
                d = (end - start) / max(length, 1e-12)
                now = sel & (times < ev.t_end)
                progress = np.maximum.accumulate((grasp[now] - grasp_at) @ d) if now.any() else 0.0
                out[now, k, :3, 3] = start + np.clip(progress, 0.0, length)[:, None] * d
                pose[:3, 3] = end
                out[times >= ev.t_end, k] = pose
    return out


def realise(scene: Scene, script: Script, *, duration: float, fps: float, imu_rate: float,
            rng: np.random.Generator) -> Episode:
    """Sample a script's frames at fps and its IMU at imu_rate over the same span.

    The span is a whole number of frames, [0, frames / fps): each frame is shown
    for 1 / fps, so the IMU covers the last frame's interval too, and telemetry
    payloads cut at frame boundaries hold evenly spaced samples.
    """
    traj = script.trajectory(random_wobble(rng))
    frames = max(1, int(round(duration * fps)))
    times = np.arange(frames) / fps
    imu_times = np.arange(max(1, int(math.ceil(frames / fps * imu_rate - 1e-9)))) / imu_rate
    gyro, accel = traj.imu(imu_times)
    phases: list[tuple[float, str]] = []
    for t, label in sorted(script.phases, key=lambda p: p[0]):
        if t < times[-1] + 1e-9 and (not phases or phases[-1][1] != label):
            phases.append((float(t), label))
    return Episode(float(fps), times, traj.poses(times), object_poses(scene, script.events, traj, times),
                   np.clip(script.gripper_track()(times)[:, 0], 0.0, 1.0), imu_times, gyro, accel,
                   tuple(phases) or ((0.0, "pause"),))

