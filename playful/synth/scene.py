"""What the synthetic world is made of: plain, typed scene records.

The renderer (``render.py``) draws a :class:`Scene` for one :class:`FrameState`;
the motion scripts (``play.py``, ``tasks.py``, via ``motion.make_episode``) read the scene's layout to plan
camera paths; ``environments.py`` builds scenes from an environment name.

World frame: z up, metres. The room is the axis-aligned box
``[0, room[0]] x [0, room[1]] x [0, room[2]]``; the floor is ``z = 0``.
Camera poses are camera-to-world ``T_wc`` in the OpenCV camera frame
(x right, y down, z forward), see ``playful.geometry``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

import numpy as np

# Pattern names a Material may use; the renderer implements each procedurally.
PATTERNS = ("plain", "checker", "stripes", "tiles", "bricks", "wood", "noise", "dots")
SHAPES = ("box", "cylinder", "sphere", "disk")


@dataclass(frozen=True)
class Material:
    """A procedural surface: a base colour, an optional pattern in a second colour."""

    colour: tuple[float, float, float]  # linear RGB in [0, 1]
    pattern: str = "plain"
    colour2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: float = 0.25  # pattern period, metres
    seed: int = 0  # for noise-like patterns

    def __post_init__(self) -> None:
        if self.pattern not in PATTERNS:
            raise ValueError(f"unknown pattern {self.pattern!r}; valid: {', '.join(PATTERNS)}")


@dataclass(frozen=True)
class Primitive:
    """One solid. ``pose`` is object-to-world (4x4, row-major nested tuples).

    Sizes by shape: box -> half extents (x, y, z); cylinder -> (radius, radius,
    half height) with its axis along object z; sphere -> (radius, radius, radius);
    disk -> (radius, radius, 0), a flat disk in the object's xy plane.
    """

    name: str
    shape: str
    size: tuple[float, float, float]
    material: Material
    pose: tuple[tuple[float, ...], ...]
    movable: bool = False

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise ValueError(f"unknown shape {self.shape!r}; valid: {', '.join(SHAPES)}")

    @property
    def pose_matrix(self) -> np.ndarray:
        return np.asarray(self.pose, dtype=np.float64)

    @property
    def position(self) -> np.ndarray:
        return self.pose_matrix[:3, 3]

    def with_pose(self, pose: np.ndarray) -> "Primitive":
        return Primitive(self.name, self.shape, self.size, self.material, as_pose_tuple(pose), self.movable)


@dataclass(frozen=True)
class Marker:
    """A flat black-and-white square fixed to a surface, with exactly known corners.

    ``corners`` are the four world points (counter-clockwise seen from the front)
    of the black square; they must form a square. A white margin ``border`` times
    the side wide surrounds it, in the same plane. Place a marker a few millimetres
    in front of its wall. Tests project the corners through the ground-truth pose
    and find them in the pixels.
    """

    name: str
    corners: tuple[tuple[float, float, float], ...]
    border: float = 0.25


@dataclass(frozen=True)
class Lighting:
    """A directional sun plus ambient term; ``direction`` points from the light."""

    direction: tuple[float, float, float] = (0.3, 0.2, -1.0)
    ambient: float = 0.45
    diffuse: float = 0.6
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class Grabber:
    """The reacher-grabber's two fingers, fixed in the camera frame (metres, OpenCV axes).

    The fingers hang below the optical axis and reach forward; ``grasp_point``
    is the point between the finger tips, where objects are held or pushed.
    ``opening`` in a FrameState scales the gap between the fingers (0 closed, 1 open).
    """

    grasp_point: tuple[float, float, float] = (0.0, 0.16, 0.45)
    finger_length: float = 0.30
    finger_width: float = 0.025
    max_gap: float = 0.14
    colour: tuple[float, float, float] = (0.15, 0.15, 0.17)


@dataclass(frozen=True)
class Scene:
    """A whole environment: room, furniture, task objects, markers and light."""

    env: str
    room: tuple[float, float, float]  # width (x), depth (y), height (z), metres
    floor: Material
    walls: tuple[Material, Material, Material, Material]  # y=0, x=W, y=D, x=0
    ceiling: Material
    furniture: tuple[Primitive, ...] = ()
    objects: tuple[Primitive, ...] = ()  # movable task objects, indexed by FrameState.object_poses
    target: Primitive | None = None  # push task: a red disk on the floor or a table
    markers: tuple[Marker, ...] = ()
    lighting: Lighting = field(default_factory=Lighting)
    grabber: Grabber = field(default_factory=Grabber)
    # Layout hints from environments.make_scene, for the motion scripts (all world metres):
    # the task surface's height (0 = floor; None: unknown, use what objects[0] stands on),
    # its usable top (x0, y0, x1, y1), where a push/stack demonstration's camera may
    # start (x0, y0, x1, y1 on the floor, clear of furniture, about 1.15 m behind
    # objects[0] as seen from the target or objects[1]), and the furniture tops things
    # can rest on (x0, y0, x1, y1, z); the open floor (z = 0) is not listed.
    work_surface_z: float | None = None
    work_region: tuple[float, float, float, float] | None = None
    start_region: tuple[float, float, float, float] | None = None
    support_surfaces: tuple[tuple[float, float, float, float, float], ...] = ()

    def initial_object_poses(self) -> np.ndarray:
        """(K, 4, 4) object-to-world poses at the start."""
        if not self.objects:
            return np.zeros((0, 4, 4))
        return np.stack([o.pose_matrix for o in self.objects])


@dataclass(frozen=True)
class Intrinsics:
    """Camera model in OpenCV's conventions (pixels; principal point at pixel centres).

    ``model`` is "pinhole" (``dist`` = k1, k2, p1, p2, k3 of cv2.projectPoints) or
    "fisheye" (``dist`` = k1..k4 of cv2.fisheye.projectPoints).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    model: str = "pinhole"
    dist: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.model not in ("pinhole", "fisheye"):
            raise ValueError(f"unknown camera model {self.model!r}; valid: pinhole, fisheye")

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float = 90.0, model: str = "pinhole",
                 dist: tuple[float, ...] = ()) -> "Intrinsics":
        f = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
        return cls(width, height, float(f), float(f), (width - 1) / 2, (height - 1) / 2, model, tuple(dist))

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def to_json(self) -> str:
        """OpenCV-style calibration JSON, the format ``--calib`` reads."""
        d = asdict(self)
        d["camera_matrix"] = self.K.tolist()
        d["dist_coeffs"] = list(self.dist)
        return json.dumps(d, indent=2)


@dataclass
class FrameState:
    """Everything that changes per frame."""

    T_wc: np.ndarray  # (4, 4) camera-to-world
    object_poses: np.ndarray  # (K, 4, 4) object-to-world, K = len(scene.objects)
    gripper: float = 1.0  # finger opening, 0 closed .. 1 open


def as_pose_tuple(pose: np.ndarray) -> tuple[tuple[float, ...], ...]:
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4):
        raise ValueError(f"pose must be 4x4, got shape {pose.shape}")
    return tuple(tuple(float(v) for v in row) for row in pose)


def translation_pose(x: float, y: float, z: float, yaw: float = 0.0) -> tuple[tuple[float, ...], ...]:
    """A pose with rotation about world z by ``yaw`` radians and the given position."""
    c, s = np.cos(yaw), np.sin(yaw)
    return as_pose_tuple(np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, z], [0, 0, 0, 1.0]]))
