"""Pose sources: sidecar discovery, interpolation to frame times, frame matching, the --poses registry."""

from __future__ import annotations

import av
import numpy as np
import pytest

from playful import geometry as g
from playful.ingest.actions import compute_actions
from playful.ingest.poses import (
    VOPoses,
    POSE_SOURCES,
    PoseSource,
    find_sidecar,
    no_poses,
    poses_at,
    poses_for,
    resolve_pose_source,
)
from playful.ingest.trajectories import TrajectoryError, read_trajectory

V = np.array([0.4, -0.2, 0.7])          # m/s
W = np.array([0.3, 1.1, -0.5])          # rad/s, about a fixed axis
R0 = g.rotvec_to_matrix(np.array([0.2, -0.4, 1.0]))
P0 = np.array([1.0, 2.0, -0.5])


def truth(t):
    """Constant velocity and angular rate: exact poses (N, 4, 4) at times t."""
    t = np.asarray(t, dtype=np.float64)
    return g.pose_from_rt(R0 @ g.rotvec_to_matrix(W * t[:, None]), P0 + V * t[:, None])


def write_tum(path, times, T, nan_rows=()):
    pos, q = g.pose_to_tq(T)
    lines = []
    for i, (t, p, r) in enumerate(zip(times, pos, q)):
        values = [np.nan] * 7 if i in nan_rows else [*p, *r]
        lines.append(" ".join(f"{v:.17g}" for v in [t, *values]))
    path.write_text("\n".join(lines) + "\n")
    return path


def tum_trajectory(tmp_path, times, nan_rows=()):
    return read_trajectory(write_tum(tmp_path / "a.tum", times, truth(times), nan_rows), "tum")


def assert_poses(T, expected, atol=1e-9):
    assert np.allclose(T[:, :3, 3], expected[:, :3, 3], atol=atol, rtol=0)
    assert np.allclose(T[:, :3, :3], expected[:, :3, :3], atol=atol, rtol=0)


def test_interpolation_is_exact_for_constant_rates(tmp_path):
    traj = tum_trajectory(tmp_path, np.arange(21) / 10)
    query = np.concatenate([np.random.default_rng(3).uniform(0, 2, 50), [0.0, 0.1, 0.35, 2.0]])
    poses = poses_at(traj, times=query, source_indices=np.arange(len(query)))
    assert poses.valid.all() and poses.source == "sidecar:tum"
    assert_poses(poses.T_wc, truth(query))


def test_frames_outside_the_time_range_are_invalid(tmp_path):
    traj = tum_trajectory(tmp_path, 0.5 + np.arange(11) / 10)  # 0.5 .. 1.5 s
    query = np.array([0.0, 0.49, 0.5, 1.0, 1.5, 1.51, 3.0])
    poses = poses_at(traj, times=query, source_indices=np.arange(7))
    assert poses.valid.tolist() == [False, False, True, True, True, False, False]
    assert np.array_equal(poses.T_wc[~poses.valid], np.tile(np.eye(4), (4, 1, 1)))


def test_lost_stretch_is_invalid_but_its_valid_ends_keep_their_pose(tmp_path):
    times = np.arange(21) / 10
    traj = tum_trajectory(tmp_path, times, nan_rows={8, 9, 10})  # 0.8 .. 1.0 s lost
    query = np.array([0.65, 0.7, 0.75, 0.8, 0.95, 1.05, 1.1, 1.15])
    poses = poses_at(traj, times=query, source_indices=np.arange(8))
    assert poses.valid.tolist() == [True, True, False, False, False, False, True, True]
    assert_poses(poses.T_wc[poses.valid], truth(query[poses.valid]))


def test_umi_lost_rows_break_interpolation(tmp_path):
    times = np.arange(8) / 10
    pos, q = g.pose_to_tq(truth(times))
    head = "frame_idx,timestamp,state,is_lost,is_keyframe,x,y,z,q_x,q_y,q_z,q_w\n"
    rows = [f"{i},{t:.17g},2,false,false," + ",".join(f"{v:.17g}" for v in [*pos[i], *q[i]])
            for i, t in enumerate(times)]
    rows[3] = "3,0,1,true,false,0,0,0,0,0,0,0"  # lost, with ORB-SLAM3's zeros (timestamp too)
    (tmp_path / "camera_trajectory.csv").write_text(head + "\n".join(rows) + "\n")
    traj = read_trajectory(tmp_path / "camera_trajectory.csv", "umi")
    query = np.array([0.15, 0.25, 0.3, 0.35, 0.45])
    poses = poses_at(traj, times=query, source_indices=np.arange(5))
    assert poses.valid.tolist() == [True, False, False, False, True]
    assert_poses(poses.T_wc[poses.valid], truth(query[poses.valid]))


def test_gap_much_longer_than_typical_spacing_is_invalid(tmp_path):
    times = np.concatenate([np.arange(11) / 10, 3.0 + np.arange(11) / 10])  # nothing in (1, 3) s
    traj = tum_trajectory(tmp_path, times)
    query = np.array([0.95, 1.0, 1.5, 2.9, 3.0, 3.05])
    poses = poses_at(traj, times=query, source_indices=np.arange(6))
    assert poses.valid.tolist() == [True, True, False, False, True, True]
    assert_poses(poses.T_wc[poses.valid], truth(query[poses.valid]))


def test_frame_indexed_formats_take_their_own_frame(tmp_path):
    T = truth(np.arange(5) / 10)
    kitti = tmp_path / "a_poses.txt"
    kitti.write_text("".join(" ".join(f"{v:.17g}" for v in P[:3].ravel()) + "\n" for P in T))
    poses = poses_at(read_trajectory(kitti, "kitti"), times=np.zeros(4),
                     source_indices=np.array([4, 0, 2, 9]))
    assert poses.valid.tolist() == [True, True, True, False]
    assert_poses(poses.T_wc[:3], T[[4, 0, 2]], atol=1e-12)
    # COLMAP: world-to-camera rows for frames 3 and 1, in file order 3, 1.
    T_cw = g.invert_pose(T)
    lines = []
    for frame in (3, 1):
        t, q = g.pose_to_tq(T_cw[frame])
        values = " ".join(f"{v:.17g}" for v in [frame, *g.xyzw_to_wxyz(q), *t])
        lines += [f"{values} 1 frame_{frame:06d}.jpg", ""]
    (tmp_path / "images.txt").write_text("\n".join(lines) + "\n")
    poses = poses_at(read_trajectory(tmp_path / "images.txt", "colmap"), times=np.zeros(4),
                     source_indices=np.array([0, 1, 2, 3]))
    assert poses.valid.tolist() == [False, True, False, True] and poses.source == "sidecar:colmap"
    assert_poses(poses.T_wc[[1, 3]], T[[1, 3]], atol=1e-12)


@pytest.mark.parametrize("relative, format", [
    ("GX010001.tum", "tum"), ("gx010001.TUM.txt", "tum"), ("GX010001_trajectory.txt", "tum"),
    ("GX010001.kitti.txt", "kitti"), ("GX010001_poses.txt", "kitti"),
    ("GX010001/images.txt", "colmap"), ("gx010001/sparse/0/images.txt", "colmap"), ("images.txt", "colmap"),
    ("sparse/0/images.txt", "colmap"), ("GX010001/camera_trajectory.csv", "umi"),
    ("camera_trajectory.csv", "umi"),
])
def test_find_sidecar_names(tmp_path, relative, format):
    videos = [tmp_path / "GX010001.MP4", tmp_path / "GX020001.MP4"]
    path = tmp_path / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("")
    assert find_sidecar(videos) == (path, format)


def test_find_sidecar_precedence_and_absence(tmp_path):
    videos = [tmp_path / "GX010001.MP4"]
    assert find_sidecar(videos) is None
    (tmp_path / "GX010002.tum").write_text("")  # another recording's file
    (tmp_path / "camera_trajectory.csv").write_text("")
    assert find_sidecar(videos) == (tmp_path / "camera_trajectory.csv", "umi")
    (tmp_path / "GX010001_poses.txt").write_text("")
    assert find_sidecar(videos) == (tmp_path / "GX010001_poses.txt", "kitti")
    (tmp_path / "GX010001.tum").write_text("")
    assert find_sidecar(videos) == (tmp_path / "GX010001.tum", "tum")


def test_pose_source_registry(tmp_path):
    videos = [tmp_path / "GX010001.MP4"]
    assert set(POSE_SOURCES) == {"auto", "sidecar", "none", "vo"}
    # without a sidecar, auto falls back to visual odometry
    assert resolve_pose_source("auto", videos) == PoseSource("vo") == resolve_pose_source("vo", videos)
    assert resolve_pose_source("vo", videos).label == "vo"
    assert isinstance(poses_for("auto", videos), VOPoses)
    assert resolve_pose_source("none", videos).label == "none"
    with pytest.raises(ValueError, match="GX010001.MP4"):
        resolve_pose_source("sidecar", videos)
    with pytest.raises(ValueError, match="auto, sidecar, none, vo"):
        resolve_pose_source("slam", videos)
    (tmp_path / "GX010001.tum").write_text("0 0 0 0 0 0 0 1\n")
    source = resolve_pose_source("auto", videos)
    expected = PoseSource("sidecar", tmp_path / "GX010001.tum", "tum")
    assert source == resolve_pose_source("sidecar", videos) == expected
    assert source.label == "sidecar:tum"
    none = no_poses(3)
    assert none.source == "none" and not none.valid.any()
    assert np.array_equal(none.T_wc, np.tile(np.eye(4), (3, 1, 1)))
    assert poses_for("none", videos) is None
    loaded = poses_for("auto", videos)
    assert loaded.source == expected and loaded.trajectory.format == "tum"
    (tmp_path / "GX010001.tum").write_text("0 0 0 0 0 0 0 2\n")
    with pytest.raises(TrajectoryError, match="GX010001.tum:1: quaternion norm"):
        poses_for("sidecar", videos)  # a bad sidecar fails when resolved, before any decoding


def test_synthetic_recording_ground_truth(tmp_path):
    from playful.synth import SynthConfig, synth

    synth(SynthConfig(out=tmp_path, recordings=1, seconds=2, fps=10, env=("kitchen",)))
    video = tmp_path / "kitchen" / "GX010001.MP4"
    assert find_sidecar([video]) == (tmp_path / "kitchen" / "GX010001.tum", "tum")
    with av.open(str(video)) as container:  # frame times from presentation timestamps
        times = np.array([float(f.time) for f in container.decode(video=0)])
    poses = poses_for("auto", [video]).at(times=times, source_indices=np.arange(len(times)))
    rows = np.loadtxt(tmp_path / "kitchen" / "GX010001.tum")
    assert len(times) == len(rows) == 20 and poses.valid.all() and poses.source == "sidecar:tum"
    tum = g.pose_from_tq(rows[:, 1:4], rows[:, 4:8])
    assert_poses(poses.T_wc, tum, atol=1e-6)
    actions = compute_actions(poses.T_wc, poses.valid, norm="none")
    translation, rotvec = g.relative_actions(tum)
    assert actions.valid[:-1].all() and not actions.valid[-1]
    assert np.allclose(actions.raw_action[:-1], translation, atol=1e-6, rtol=0)
    assert np.allclose(actions.action[:-1], translation, atol=1e-6, rtol=0)
    assert np.allclose(actions.rot_delta[:-1], rotvec, atol=1e-6, rtol=0)
