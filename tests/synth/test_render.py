"""The renderer: pixels agree with the camera model and the scene's ground truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from playful.synth import textures
from playful.synth.render import Renderer, camera_rays
from playful.synth.scene import (
    FrameState,
    Intrinsics,
    Lighting,
    Marker,
    Material,
    Primitive,
    Scene,
    translation_pose,
)
from tests.synth.helpers import find_black_square, look_at, project

GREY = Material((0.45, 0.45, 0.45))
FISHEYE = Intrinsics(320, 240, 320 / 2 / np.radians(60), 320 / 2 / np.radians(60), 159.5, 119.5, "fisheye",
                     (0.05, -0.01, 0.002, 0.0))
CAMERAS = {
    "pinhole": Intrinsics.from_fov(320, 240, 90),
    "distorted": Intrinsics(320, 240, 170.0, 172.0, 161.3, 118.2, "pinhole", (-0.12, 0.03, 0.001, -0.0005, 0.0)),
    "fisheye": FISHEYE,
}


def marker_on_far_wall(x: float, z: float, side: float, D: float) -> Marker:
    """A square on wall y = D facing -y (into the room), counter-clockwise seen from the front."""
    y, h = D - 0.003, side / 2
    return Marker("m", ((x + h, y, z - h), (x - h, y, z - h), (x - h, y, z + h), (x + h, y, z + h)))


def room(**kw) -> Scene:
    return Scene(**{"env": "test", "room": (5.0, 5.0, 2.8), "floor": GREY, "walls": (GREY,) * 4, "ceiling": GREY,
                    **kw})


def no_objects(T) -> FrameState:
    return FrameState(T, np.zeros((0, 4, 4)), 1.0)


@pytest.mark.parametrize("name", list(CAMERAS))
def test_rays_invert_the_camera_model(name):
    intr = CAMERAS[name]
    rays, valid = camera_rays(intr)
    assert rays.shape == (240, 320, 3) and rays.dtype == np.float32
    assert np.allclose(np.linalg.norm(rays, axis=2), 1, atol=1e-6)
    uv = project(rays[valid].astype(np.float64), np.eye(4), intr)
    v, u = np.nonzero(valid)
    assert valid.mean() > 0.97
    assert np.abs(uv - np.stack([u, v], 1)).max() < 5e-3  # pixel centres are integers


POSES = [  # camera centre, looked-at point on the far wall, roll
    ((2.5, 3.3, 1.5), (2.5, 5.0, 1.5), 0.0),
    ((1.9, 3.5, 1.2), (2.6, 5.0, 1.6), 0.3),
    ((3.4, 3.0, 1.7), (2.2, 5.0, 1.3), -0.5),
    ((2.0, 3.8, 1.4), (2.7, 5.0, 1.2), 1.2),
]


@pytest.mark.parametrize("name", list(CAMERAS))
@pytest.mark.parametrize("pose", POSES)
def test_marker_corners_are_where_the_pose_projects_them(name, pose):
    intr = CAMERAS[name]
    marker = marker_on_far_wall(2.5, 1.45, 0.3, 5.0)
    scene = room(markers=(marker,))
    T = look_at(*pose)
    rgb = Renderer(scene, intr).render(no_objects(T))
    truth = project(np.array(marker.corners), T, intr)
    found, dark = find_black_square(rgb, truth)
    errors = np.linalg.norm(found[:, None] - truth[None], axis=2).min(axis=0)  # nearest found corner
    assert errors.max() < 0.5, f"corner errors {errors} px"
    # Every edge pixel agrees too: the dark mask equals the projected square, densely traced.
    s = np.linspace(0, 1, 200)[:, None]
    c = np.array(marker.corners)
    outline = np.concatenate([project(c[i] + s * (c[(i + 1) % 4] - c[i]), T, intr) for i in range(4)])
    poly = np.zeros(rgb.shape[:2], np.uint8)
    cv2.fillPoly(poly, [np.round(outline * 16).astype(np.int32)], 1, cv2.LINE_8, shift=4)
    perimeter = cv2.arcLength(outline.astype(np.float32), True)
    assert np.count_nonzero(dark != poly.astype(bool)) < 0.8 * perimeter


def edge_line_corners(grey: np.ndarray, near: np.ndarray, mid: float) -> np.ndarray:
    """Corners where lines fitted to each edge's sub-pixel mid-grey crossings meet (straight edges only).

    ``near`` (4, 2) only says where to look: each edge is searched within 4 px
    along its normal, and the crossing is interpolated between pixel values.
    """
    lines = []
    for i in range(4):
        a, b = near[i], near[(i + 1) % 4]
        t = (b - a) / np.linalg.norm(b - a)
        offsets = np.linspace(-4, 4, 161)[:, None] * np.array([-t[1], t[0]])
        pts = []
        for f in np.linspace(0.2, 0.8, 25):
            q = (a + f * (b - a) + offsets).astype(np.float32)
            d = cv2.remap(grey, q[:, :1], q[:, 1:], cv2.INTER_LINEAR).ravel() - mid
            k = np.flatnonzero(np.sign(d[:-1]) != np.sign(d[1:]))
            if k.size:
                k = k[np.argmin(np.abs(k - 80))]
                pts.append(q[k] + d[k] / (d[k] - d[k + 1]) * (q[k + 1] - q[k]))
        pts = np.array(pts)
        lines.append((pts.mean(axis=0), np.linalg.svd(pts - pts.mean(axis=0))[2][0]))
    corners = []
    for (c1, d1), (c2, d2) in zip(lines[-1:] + lines[:-1], lines):
        s = np.linalg.solve(np.stack([d1, -d2], 1), c2 - c1)
        corners.append(c1 + s[0] * d1)
    return np.array(corners)


@pytest.mark.parametrize("pose", POSES)
def test_marker_edges_are_straight_lines_through_the_projected_corners(pose):
    intr = CAMERAS["pinhole"]
    marker = marker_on_far_wall(2.5, 1.45, 0.3, 5.0)
    T = look_at(*pose)
    grey = cv2.cvtColor(Renderer(room(markers=(marker,)), intr).render(no_objects(T)), cv2.COLOR_RGB2GRAY)
    truth = project(np.array(marker.corners), T, intr)
    _, dark = find_black_square(grey[..., None].repeat(3, axis=2), truth)
    grow = lambda m, k: cv2.dilate(m.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
    border = grow(dark, 9) & ~grow(dark, 5)  # a ring inside the white margin
    mid = (np.median(grey[dark]) + np.median(grey[border])) / 2
    errors = np.linalg.norm(edge_line_corners(grey.astype(np.float32), truth, mid) - truth, axis=1)
    assert errors.max() < 0.25, f"corner errors {errors} px"


def test_same_inputs_give_identical_pixels():
    scene = room(objects=(Primitive("cube", "box", (0.05, 0.05, 0.05), Material((0.2, 0.4, 0.9), "dots",
                                                                              (1, 1, 1), 0.03),
                                    translation_pose(2.5, 3.0, 0.05), True),),
                 markers=(marker_on_far_wall(2.5, 1.4, 0.25, 5.0),),
                 floor=Material((0.6, 0.5, 0.3), "wood", (0.4, 0.3, 0.2), 0.2))
    state = FrameState(look_at((2.5, 1.5, 1.4), (2.5, 3.0, 0.3), 0.1), scene.initial_object_poses(), 0.4)
    a = Renderer(scene, CAMERAS["pinhole"]).render(state)
    renderer = Renderer(scene, CAMERAS["pinhole"])
    b, c = renderer.render(state), renderer.render(state)
    assert a.dtype == np.uint8 and a.shape == (240, 320, 3)
    assert np.array_equal(a, b) and np.array_equal(b, c)


def test_flat_floor_has_exact_lambert_shading():
    light = Lighting(direction=(0.3, 0.2, -1.0), ambient=0.4, diffuse=0.5, tint=(1.0, 0.9, 0.8))
    albedo = (0.5, 0.6, 0.3)
    scene = room(floor=Material(albedo), lighting=light)
    rgb = Renderer(scene, CAMERAS["pinhole"]).render(no_objects(look_at((2.5, 1.0, 1.5), (2.5, 2.5, 0.0))))
    n_l = 1.0 / np.linalg.norm(light.direction)  # floor normal (0, 0, 1) against the light
    expected = textures.encode(np.array(albedo) * light.tint * (light.ambient + light.diffuse * n_l)).astype(int)
    assert np.abs(rgb[200:230, 10:100].reshape(-1, 3).astype(int) - expected).max() <= 1


def finger_columns(rgb: np.ndarray, row: int) -> np.ndarray:
    """Columns of the dark grabber pixels on one row (the room is bright)."""
    return np.flatnonzero(rgb[row].astype(int).sum(axis=1) < 3 * 140)


def test_grabber_fingers_show_at_the_bottom_and_open():
    scene = room(floor=Material((0.9, 0.9, 0.9)), walls=(Material((0.9, 0.9, 0.9)),) * 4)
    renderer = Renderer(scene, CAMERAS["pinhole"])
    T = look_at((2.5, 1.0, 1.4), (2.5, 4.0, 1.0))
    closed = renderer.render(FrameState(T, np.zeros((0, 4, 4)), 0.0))
    half = renderer.render(FrameState(T, np.zeros((0, 4, 4)), 0.5))
    wide = renderer.render(FrameState(T, np.zeros((0, 4, 4)), 1.0))
    assert finger_columns(wide, 239).size > 0 and finger_columns(wide, 60).size == 0  # bottom only
    row = 190  # close to the tips
    spans = []
    for img in (closed, half, wide):
        cols = finger_columns(img, row)
        gaps = np.diff(cols)
        spans.append(int(gaps.max()) if gaps.size and gaps.max() > 1 else 0)
    assert spans[0] < spans[1] < spans[2], spans
    assert spans[2] - spans[0] > 30  # the tips move tens of pixels apart
    c = finger_columns(wide, row)
    assert abs((c.min() + c.max()) / 2 - 159.5) < 2  # symmetric about the optical axis


def test_objects_move_with_their_pose_and_occlude():
    blue, yellow = Material((0.1, 0.2, 0.9)), Material((0.9, 0.8, 0.1))
    cube = Primitive("cube", "box", (0.06, 0.06, 0.06), blue, translation_pose(2.0, 3.0, 0.06), True)
    ball = Primitive("ball", "sphere", (0.07, 0.07, 0.07), yellow, translation_pose(3.0, 3.0, 0.07), True)
    scene = room(objects=(cube, ball))
    intr = CAMERAS["pinhole"]
    renderer = Renderer(scene, intr)
    T = look_at((2.5, 1.6, 1.3), (2.5, 3.0, 0.0))
    poses = scene.initial_object_poses()
    img = renderer.render(FrameState(T, poses, 1.0))
    (u0, v0), (u1, v1) = np.round(project(poses[:, :3, 3], T, intr)).astype(int)
    assert img[v0, u0, 2] > 150 and img[v0, u0, 0] < 100  # blue cube where its centre projects
    assert img[v1, u1, 0] > 150 and img[v1, u1, 2] < 100  # yellow ball
    moved = poses.copy()
    moved[0, :3, 3] = (3.0, 2.6, 0.06)  # the cube now stands in front of the ball
    img2 = renderer.render(FrameState(T, moved, 1.0))
    floor = textures.encode(np.array(GREY.colour) * (0.45 + 0.6 / np.linalg.norm((0.3, 0.2, -1.0))))
    assert np.array_equal(img2[v0, u0], floor)  # bare floor again
    u2, v2 = np.round(project(moved[:1, :3, 3], T, intr)[0]).astype(int)
    assert img2[v2, u2, 2] > 150 and img2[v2, u2, 0] < 100


def test_red_target_disk_and_furniture_are_drawn():
    target = Primitive("target", "disk", (0.1, 0.1, 0.0), Material((0.85, 0.05, 0.05)),
                       translation_pose(2.5, 2.5, 0.7501))
    table = Primitive("table", "box", (0.5, 0.4, 0.02), Material((0.6, 0.4, 0.2), "wood", (0.4, 0.3, 0.1), 0.1),
                      translation_pose(2.5, 2.5, 0.73))
    leg = Primitive("leg", "cylinder", (0.03, 0.03, 0.355), Material((0.2, 0.2, 0.2)),
                    translation_pose(2.1, 2.2, 0.355))
    scene = room(furniture=(table, leg), target=target)
    intr = CAMERAS["pinhole"]
    T = look_at((2.5, 1.3, 1.5), (2.5, 2.5, 0.75))
    img = Renderer(scene, intr).render(no_objects(T))
    u, v = np.round(project(np.array([[2.5, 2.5, 0.75]]), T, intr)[0]).astype(int)
    r, g, b = img[v, u].astype(int)
    assert r > 150 and g < 80 and b < 80
    u, v = np.round(project(np.array([[2.5, 2.3, 0.75]]), T, intr)[0]).astype(int)  # table top, off the disk
    assert img[v, u, 0] > img[v, u, 2] + 30  # brown wood
    u, v = np.round(project(np.array([[2.1, 2.17, 0.3]]), T, intr)[0]).astype(int)  # the leg's near side
    assert img[v, u].max() < 110


def test_fisheye_pixels_outside_the_model_are_black():
    intr = Intrinsics(200, 200, 40.0, 40.0, 99.5, 99.5, "fisheye", (0.0, 0.0, 0.0, 0.0))  # r = f theta
    _, valid = camera_rays(intr)
    assert not valid[0, 0] and valid[100, 100]
    img = Renderer(room(), intr).render(no_objects(look_at((2.5, 2.5, 1.4), (2.5, 4.0, 1.4))))
    assert (img[~valid] == 0).all() and (img[valid].max(axis=1) > 0).all()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["pinhole", "fisheye"])
def test_culling_never_cuts_a_solid(name, monkeypatch):
    """The screen rectangles only save work: intersecting every solid everywhere gives the same image."""
    from playful.synth.environments import make_scene

    scene = make_scene("kitchen", "play", np.random.default_rng(3))
    renderer = Renderer(scene, CAMERAS[name])
    rng = np.random.default_rng(0)
    W, D, _ = scene.room
    states = []
    for _ in range(6):
        centre = (*rng.uniform((0.5, 0.5), (W - 0.5, D - 0.5)), rng.uniform(0.9, 1.6))
        aim = (*rng.uniform((0, 0), (W, D)), rng.uniform(0.0, 1.2))
        states.append(FrameState(look_at(centre, aim, rng.normal(0, 0.2)), scene.initial_object_poses(),
                                 rng.uniform()))
    culled = [renderer.render(s) for s in states]
    everywhere = lambda centres, radii, corners=None: [(0, 240, 0, 320)] * len(radii)
    monkeypatch.setattr(renderer._culler, "rects", everywhere)
    for state, image in zip(states, culled):
        assert np.array_equal(renderer.render(state), image)


@pytest.mark.parametrize("pattern", ["plain", "checker", "stripes", "tiles", "bricks", "wood", "noise", "dots"])
def test_patterns_are_deterministic_colours_between_their_two_colours(pattern):
    m = Material((0.8, 0.2, 0.1), pattern, (0.1, 0.3, 0.7), 0.2, seed=4)
    s, t = np.meshgrid(np.linspace(0, 2, 300), np.linspace(0, 1, 150))
    rgb = textures.evaluate(m, s, t)
    assert rgb.shape == (150, 300, 3) and rgb.dtype == np.float32
    assert np.array_equal(rgb, textures.evaluate(m, s, t))
    assert rgb.min() >= 0 and rgb.max() <= 1
    spread = np.ptp(rgb.reshape(-1, 3), axis=0).max()
    assert spread == 0 if pattern == "plain" else spread > 0.2
    if pattern == "checker":  # period 0.2 m: cells alternate
        assert np.allclose(textures.evaluate(m, np.array([0.05, 0.25]), np.array([0.05, 0.05])),
                           [m.colour, m.colour2])
