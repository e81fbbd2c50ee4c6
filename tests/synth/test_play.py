"""Scene layout as a walker sees it and the play generator (playful.synth.play)."""

from __future__ import annotations

import numpy as np
import pytest

from playful.synth.play import Footprints, half_height, play_script
from playful.synth.trajectory import Release, realise
from tests.synth.helpers import TABLE_TOP, grasp_points, pitch_deg, room_scene, staged


@pytest.fixture(scope="module")
def played():
    scene = room_scene()
    script, seconds = play_script(scene, seconds=240.0, rng=np.random.default_rng(4))
    return scene, script, realise(scene, script, duration=seconds, fps=10.0, imu_rate=200.0,
                                  rng=np.random.default_rng(1))


def test_play_is_varied(played):
    scene, script, ep = played
    labels = set(ep.phase_labels())
    assert {"walk", "turn", "pause", "approach", "grasp", "lift", "carry", "retreat"} <= labels
    assert {"place", "drop"} & labels and ep.gripper.min() < 0.6 and ep.gripper.max() == 1.0
    moved = np.linalg.norm(ep.object_poses[-1, :, :3, 3] - ep.object_poses[0, :, :3, 3], axis=1)
    assert moved.max() > 0.1  # something got carried elsewhere
    c = ep.T_wc[:, :3, 3]
    assert np.ptp(c[:, 0]) > 2.0 and np.ptp(c[:, 1]) > 1.5  # walked around the room
    yaw_rate = np.abs(ep.gyro).max()
    assert yaw_rate > 1.5  # fast turns or shakes


def test_play_stays_in_the_room_and_off_the_furniture(played):
    scene, _, ep = played
    c, (W, D, _) = ep.T_wc[:, :3, 3], scene.room
    assert c[:, 0].min() > 0.25 and c[:, 1].min() > 0.25 and c[:, 0].max() < W - 0.25 and c[:, 1].max() < D - 0.25
    g = grasp_points(scene, ep.T_wc)
    assert g[:, 0].min() > 0 and g[:, 1].min() > 0 and g[:, 0].max() < W and g[:, 1].max() < D
    labels = ep.phase_labels()
    roaming = np.isin(labels, ["walk", "turn", "look", "pause", "jerk"])
    footprints = Footprints.of(scene)
    assert len(footprints.top) == 2  # the rug is walked over
    assert not footprints.inside(c[roaming, :2], 0.2).any()
    walking = labels == "walk"
    assert 1.2 <= c[walking, 2].min() and c[walking, 2].max() <= 1.6
    pitch = pitch_deg(ep.T_wc)
    assert 18.5 < pitch[walking].min() and pitch[walking].max() < 42
    assert 14 < pitch.min() and pitch.max() < 56


def test_play_objects_rest_on_surfaces_and_follow_the_grasp_point(played):
    scene, script, ep = played
    grasp = grasp_points(scene, ep.T_wc)
    for k, obj in enumerate(scene.objects):
        bottom = ep.object_poses[:, k, 2, 3] - half_height(obj)
        assert bottom.min() > -1e-9
        events = sorted((e for e in script.events if e.k == k), key=lambda e: e.t)
        held = np.zeros(len(ep.times), bool)
        for grab, release in zip(events[::2], events[1::2]):
            assert isinstance(release, Release)
            during = (ep.times >= grab.t) & (ep.times < release.t)
            if grab.t > ep.times[-1]:  # planned beyond the end of the recording
                continue
            offset = grasp[during] - ep.object_poses[during, k, :3, 3]
            np.testing.assert_allclose(offset, offset[:1].repeat(len(offset), 0), atol=1e-9)
            assert np.abs(offset).max() < 1e-6  # grabbed at its centre
            fall = np.sqrt(2 * 0.4 / 9.80665)
            held |= (ep.times >= grab.t) & (ep.times < release.t + fall)
        rests = bottom[~held]
        on_surface = np.isclose(rests, 0.0, atol=1e-9) | np.isclose(rests, TABLE_TOP, atol=1e-9)
        assert on_surface.all(), rests[~on_surface]
        R = ep.object_poses[:, k, :3, :3]
        np.testing.assert_allclose(R[:, 2], np.broadcast_to([0, 0, 1.0], (len(R), 3)), atol=1e-12)  # upright


def test_play_puts_things_only_on_the_hinted_surfaces_or_the_floor():
    spot = (1.5, 2.2, 2.5, 2.8, TABLE_TOP)  # part of the table top
    scene = staged(room_scene(), support_surfaces=(spot,))
    script, seconds = play_script(scene, seconds=400.0, rng=np.random.default_rng(2))
    releases = [e for e in script.events if isinstance(e, Release)]
    assert len(releases) >= 3
    ep = realise(scene, script, duration=seconds, fps=10.0, imu_rate=200.0, rng=np.random.default_rng(0))
    for e in releases:
        k, i = e.k, int(np.searchsorted(ep.times, e.t + 1.0))
        if i < len(ep.times):
            x, y, z = ep.object_poses[i, k, :3, 3]
            bottom = z - half_height(scene.objects[k])
            on_spot = spot[0] <= x <= spot[2] and spot[1] <= y <= spot[3] and abs(bottom - TABLE_TOP) < 1e-9
            assert on_spot or abs(bottom) < 1e-9, (x, y, bottom)
