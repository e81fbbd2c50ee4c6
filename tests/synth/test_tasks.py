"""Push and stack expert demonstrations (playful.synth.tasks)."""

from __future__ import annotations

import numpy as np
import pytest

from playful.synth.motion import make_episode
from playful.synth.play import half_height, reach_along
from playful.synth.scene import Scene
from tests.synth.helpers import TABLE_TOP, grasp_points, pitch_deg, room_scene, staged

LAYOUTS = [  # (cube xy, can xy, target xy, cube yaw), all on the table x 1.4..2.6, y 2.1..2.9
    ((2.1, 2.3), (2.3, 2.6), (1.8, 2.7), 0.3),
    ((1.7, 2.4), (2.2, 2.75), (2.3, 2.2), 0.0),
    ((2.2, 2.7), (1.6, 2.3), (2.25, 2.3), 1.0),
]


def layout(i: int) -> Scene:
    cube, can, target, yaw = LAYOUTS[i]
    return room_scene(cube=cube, can=can, target=target, cube_yaw=yaw)


def frames(ep, label: str) -> np.ndarray:
    return np.flatnonzero(ep.phase_labels() == label)


@pytest.mark.parametrize("i", range(len(LAYOUTS)))
def test_push_slides_the_object_onto_the_target(i):
    scene = layout(i)
    ep = make_episode(scene, "push", seconds=10.0, fps=10.0, rng=np.random.default_rng(i))
    obj, p0, goal = scene.objects[0], scene.objects[0].position, scene.target.position
    pos = ep.object_poses[:, 0, :3, 3]
    np.testing.assert_allclose(pos[-1, :2], goal[:2], atol=1e-9)
    np.testing.assert_allclose(pos[:, 2], p0[2], atol=1e-12)  # slides on the surface
    still = np.broadcast_to(scene.objects[1].pose_matrix, (len(pos), 4, 4))
    np.testing.assert_array_equal(ep.object_poses[:, 1], still)
    push = frames(ep, "push")
    before = np.arange(push[0])
    np.testing.assert_allclose(pos[before], np.broadcast_to(p0, (len(before), 3)), atol=1e-12)
    d = (goal[:2] - p0[:2]) / np.linalg.norm(goal[:2] - p0[:2])
    gap = reach_along(obj, d) + 0.01
    grasp = grasp_points(scene, ep.T_wc)
    contact = grasp[push, :2] + gap * d
    np.testing.assert_allclose(pos[push, :2], contact, atol=4e-3)  # pushed by the fingers
    np.testing.assert_allclose(grasp[push, 2], p0[2], atol=4e-3)  # at the object's height
    moved = ep.T_wc[push[-1], :2, 3] - ep.T_wc[push[0], :2, 3]
    assert moved @ d / np.linalg.norm(moved) > 0.99  # the action points at the target
    assert (ep.gripper == 0).all()
    assert [label for _, label in ep.phases][:2] == ["approach", "push"] and ep.phases[-1][1] == "retreat"
    start = ep.T_wc[0, :3, 3]
    assert 0.75 < np.linalg.norm(start[:2] - p0[:2]) < 1.55 and 1.2 < start[2] < 1.6
    assert 3.0 < ep.duration < 10.0
    assert 20 < pitch_deg(ep.T_wc).min() and pitch_deg(ep.T_wc).max() < 50


def test_push_motion_depends_on_the_layout():
    eps = [make_episode(layout(i), "push", seconds=10.0, fps=10.0, rng=np.random.default_rng(0)) for i in range(3)]
    headings = [ep.T_wc[frames(ep, "push")[-1], :2, 3] - ep.T_wc[frames(ep, "push")[0], :2, 3] for ep in eps]
    angles = [np.arctan2(h[1], h[0]) for h in headings]
    assert min(abs(a - b) for a, b in [(angles[0], angles[1]), (angles[1], angles[2]), (angles[0], angles[2])]) > 0.5


@pytest.mark.parametrize("i", range(len(LAYOUTS)))
def test_stack_puts_the_nearer_object_on_top_of_the_farther(i):
    scene = layout(i)
    ep = make_episode(scene, "stack", seconds=12.0, fps=10.0, rng=np.random.default_rng(10 + i))
    a, b = scene.objects
    pos = ep.object_poses[:, 0, :3, 3]
    top = b.position[2] + half_height(b)
    np.testing.assert_allclose(pos[-1], [b.position[0], b.position[1], top + half_height(a)], atol=1e-9)
    np.testing.assert_array_equal(ep.object_poses[:, 1], np.broadcast_to(b.pose_matrix, (len(pos), 4, 4)))
    assert (pos[:, 2] - half_height(a)).min() > TABLE_TOP - 1e-9  # never through the table
    carried = np.concatenate([frames(ep, "lift"), frames(ep, "carry")])
    offset = grasp_points(scene, ep.T_wc)[carried] - pos[carried]
    np.testing.assert_allclose(offset, 0.0, atol=1e-9)  # held exactly at the grasp point
    assert np.ptp(pos[carried, 2]) > 0.05 and np.linalg.norm(pos[carried[-1], :2] - pos[carried[0], :2]) > 0.2
    grasp = frames(ep, "grasp")
    before = np.arange(grasp[0])
    np.testing.assert_allclose(pos[before], np.broadcast_to(a.position, (len(before), 3)), atol=1e-12)
    assert ep.gripper[grasp[0] - 1] > 0.99 and ep.gripper[carried].max() < 0.9 and ep.gripper[-1] > 0.99
    start = ep.T_wc[0, :2, 3]
    assert np.linalg.norm(start - a.position[:2]) < np.linalg.norm(start - b.position[:2])
    assert [label for _, label in ep.phases] == ["approach", "grasp", "lift", "carry", "place", "retreat"]
    assert 3.0 < ep.duration < 12.0


def test_demonstrations_fit_the_time_asked_for_up_to_twice_as_fast():
    scene = layout(0)
    need = make_episode(scene, "stack", seconds=60.0, fps=10.0, rng=np.random.default_rng(5)).duration
    squeezed = make_episode(scene, "stack", seconds=need * 0.7, fps=10.0, rng=np.random.default_rng(5))
    assert squeezed.duration == pytest.approx(need * 0.7, abs=0.11)
    floor = make_episode(scene, "stack", seconds=1.0, fps=10.0, rng=np.random.default_rng(5))
    assert floor.duration == pytest.approx(need / 2, abs=0.11)
    np.testing.assert_allclose(floor.object_poses[-1], squeezed.object_poses[-1], atol=1e-9)


def test_start_region_and_work_surface_fields_are_used():
    base = layout(1)
    scene = staged(base, work_surface_z=TABLE_TOP, start_region=(0.6, 0.6, 1.6, 1.6))
    for kind in ("push", "stack"):
        ep = make_episode(scene, kind, seconds=10.0, fps=10.0, rng=np.random.default_rng(3))
        x, y = ep.T_wc[0, :2, 3]
        assert 0.6 <= x <= 1.6 and 0.6 <= y <= 1.6


def test_demonstrations_reject_scenes_without_what_they_need():
    scene = layout(0)
    lonely = Scene(scene.env, scene.room, scene.floor, scene.walls, scene.ceiling, scene.furniture, scene.objects[:1])
    with pytest.raises(ValueError, match="target"):
        make_episode(lonely, "push", seconds=5.0, fps=10.0, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="two"):
        make_episode(lonely, "stack", seconds=5.0, fps=10.0, rng=np.random.default_rng(0))
    done = room_scene(cube=(1.8, 2.7), target=(1.8, 2.7))
    with pytest.raises(ValueError, match="already"):
        make_episode(done, "push", seconds=5.0, fps=10.0, rng=np.random.default_rng(0))
