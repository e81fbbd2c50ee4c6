"""Sidecar trajectory readers: hand-written files with known poses, and every malformed case."""

from __future__ import annotations

import numpy as np
import pytest

from playful import geometry as g
from playful.ingest.trajectories import (
    TRAJECTORY_FORMATS,
    TrajectoryError,
    frame_index_from_name,
    read_trajectory,
)

S = np.sqrt(0.5)
# 90 degrees about x (y -> z): a literal matrix to check quaternion order by hand.
R_X90 = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
# A rotation with no symmetry between axes, so any swapped component shows.
R_ODD = g.rotvec_to_matrix(np.array([0.3, -0.5, 0.8]))
Q_ODD = g.matrix_to_quat(R_ODD)  # xyzw
UMI_HEADER = "frame_idx,timestamp,state,is_lost,is_keyframe,x,y,z,q_x,q_y,q_z,q_w\n"


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def fmt(values):
    return " ".join(f"{v:.17g}" for v in values)


def test_tum_reads_camera_to_world_scalar_last(tmp_path):
    text = ("# timestamp tx ty tz qx qy qz qw\n"
            f"0.0 1 2 3 {S} 0 0 {S}\n"
            f"0.1 {fmt([-1, 0.5, 2])} {fmt(Q_ODD)}\n")
    traj = read_trajectory(write(tmp_path, "a.tum", text), "tum")
    assert traj.format == "tum" and traj.frame_indices is None and traj.image_names is None
    assert np.array_equal(traj.times, [0.0, 0.1]) and traj.valid.all()
    assert np.allclose(traj.T_wc[0, :3, :3], R_X90, atol=1e-12)
    assert np.allclose(traj.T_wc[0, :3, 3], [1, 2, 3])
    assert np.allclose(traj.T_wc[1, :3, :3], R_ODD, atol=1e-12)
    assert np.allclose(traj.T_wc[1, :3, 3], [-1, 0.5, 2])


def test_tum_nan_rows_are_invalid_not_errors(tmp_path):
    text = "0 0 0 0 0 0 0 1\n0.1 nan nan nan nan nan nan nan\n0.2 1 0 0 0 0 0 1\n"
    traj = read_trajectory(write(tmp_path, "a.tum", text), "tum")
    assert traj.valid.tolist() == [True, False, True]
    assert np.array_equal(traj.T_wc[1], np.eye(4))  # identity where invalid


def test_kitti_rows_are_video_frames(tmp_path):
    rows = [g.pose_from_rt(np.eye(3), [0, 0, 0]), g.pose_from_rt(R_ODD, [0.2, -0.1, 1.5])]
    text = "".join(fmt(T[:3].ravel()) + "\n" for T in rows)
    traj = read_trajectory(write(tmp_path, "a_poses.txt", text), "kitti")
    assert traj.frame_indices.tolist() == [0, 1] and traj.times is None
    assert np.allclose(traj.T_wc, rows, atol=1e-12)


def test_colmap_inverts_world_to_camera_with_centre(tmp_path):
    # 90 degrees about z, world-to-camera, QW first; t = (1, 2, 3).
    # R_cw = [[0,-1,0],[1,0,0],[0,0,1]]; centre c = -R_cw^T t = -(2, -1, 3) = (-2, 1, -3).
    q_wxyz = g.xyzw_to_wxyz(Q_ODD)
    text = ("# Image list with two lines of data per image:\n"
            "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n"
            f"1 {S} 0 0 {S} 1 2 3 1 frame_000007.jpg\n"
            "100.5 200.5 -1 3.0 4.0 12\n"
            f"2 {fmt(q_wxyz)} 0.5 -0.25 2 1 GX010001_000123.png\n"
            "\n")
    traj = read_trajectory(write(tmp_path, "images.txt", text), "colmap")
    assert traj.image_names == ("frame_000007.jpg", "GX010001_000123.png")
    assert traj.frame_indices.tolist() == [7, 123]
    assert np.allclose(traj.T_wc[0, :3, 3], [-2, 1, -3], atol=1e-12)
    assert np.allclose(traj.T_wc[0, :3, :3], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-12)
    assert np.allclose(traj.T_wc[1, :3, :3], R_ODD.T, atol=1e-12)
    assert np.allclose(traj.T_wc[1, :3, 3], -R_ODD.T @ [0.5, -0.25, 2], atol=1e-12)
    assert not np.allclose(traj.T_wc[1, :3, 3], [0.5, -0.25, 2])


def test_frame_index_rule():
    assert frame_index_from_name("frame_000123.jpg") == 123
    assert frame_index_from_name("GX010001_000123.png") == 123
    assert frame_index_from_name("sub/000007.jpg") == 7
    assert frame_index_from_name("frame.jpg") is None


def test_umi_lost_rows_are_invalid(tmp_path):
    text = (UMI_HEADER
            + "0,0.000000,1,true,false,0,0,0,0,0,0,0\n"  # lost before initialisation: zero quaternion
            + f"1,0.033367,2,false,true,1,2,3,{','.join(f'{v:.17g}' for v in Q_ODD)}\n"
            + "2,0.066733,2,true,false,0,0,0,0,0,0,0\n"
            + f"3,0.100100,2,false,false,1.5,2,3,{S},0,0,{S}\n")
    traj = read_trajectory(write(tmp_path, "camera_trajectory.csv", text), "umi")
    assert traj.valid.tolist() == [False, True, False, True]
    assert np.allclose(traj.times, [0.0, 0.033367, 0.066733, 0.1001])
    assert np.allclose(traj.T_wc[1, :3, :3], R_ODD, atol=1e-12)
    assert np.allclose(traj.T_wc[3, :3, :3], R_X90, atol=1e-12)
    assert np.allclose(traj.T_wc[3, :3, 3], [1.5, 2, 3])


def test_unknown_format_lists_valid_ones(tmp_path):
    with pytest.raises(ValueError, match="tum, kitti, colmap, umi"):
        read_trajectory(tmp_path / "x", "euroc")
    assert list(TRAJECTORY_FORMATS) == ["tum", "kitti", "colmap", "umi"]


UMI_ROW = "5,0.5,2,false,false,0,0,0,0,0,0,1\n"
MALFORMED = {
    "tum columns": ("a.tum", "tum", "0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 1\n", 2, "expected 8 values"),
    "tum non-numeric": ("a.tum", "tum", "0 0 0 0 0 0 0 1\n# c\n0.1 0 0 x 0 0 0 1\n", 3, "'x' is not a number"),
    "tum non-unit quaternion": ("a.tum", "tum", "0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0.5 1\n", 2, "norm"),
    "tum unsorted": ("a.tum", "tum", "0.2 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n", 2, "not sorted"),
    "tum duplicate": ("a.tum", "tum", "0.1 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n", 2, "duplicate"),
    "tum nan time": ("a.tum", "tum", "0 0 0 0 0 0 0 1\nnan 0 0 0 0 0 0 1\n", 2, "not a finite"),
    "kitti columns": ("a.txt", "kitti", "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n", 2, "expected 12"),
    "kitti non-numeric": ("a.txt", "kitti", "1 0 0 0 0 1 0 0 0 0 one 0\n", 1, "'one' is not a number"),
    "kitti not orthonormal": ("a.txt", "kitti", "1 0 0 0 0 1 0 0 0 0 1 0\n1 0.1 0 0 0 1 0 0 0 0 1 0\n",
                              2, "not orthonormal"),
    "kitti reflection": ("a.txt", "kitti", "-1 0 0 0 0 1 0 0 0 0 1 0\n", 1, "not orthonormal"),
    "colmap fields": ("images.txt", "colmap", "# h\n1 1 0 0 0 0 0 0 1\n\n", 2, "expected 10 fields"),
    "colmap non-numeric": ("images.txt", "colmap", "1 1 0 0 0 0 zero 0 1 f_000001.jpg\n\n", 1, "'zero'"),
    "colmap non-unit quaternion": ("images.txt", "colmap", "1 2 0 0 0 0 0 0 1 f_000001.jpg\n\n", 1, "norm"),
    "colmap name": ("images.txt", "colmap", "#\n1 1 0 0 0 0 0 0 1 left.jpg\n\n", 2, "no trailing frame number"),
    "colmap duplicate frame": ("images.txt", "colmap",
                               "1 1 0 0 0 0 0 0 1 a_000001.jpg\n\n2 1 0 0 0 0 0 0 1 b_000001.jpg\n\n",
                               3, "already given on line 1"),
    "colmap missing points line": ("images.txt", "colmap",
                                   "1 1 0 0 0 0 0 0 1 a_000001.jpg\n2 1 0 0 0 0 0 0 1 a_000002.jpg\n",
                                   2, "POINTS2D"),
    "umi header": ("camera_trajectory.csv", "umi", "frame_idx,timestamp,x,y,z\n", 1, "header lacks"),
    "umi columns": ("camera_trajectory.csv", "umi", UMI_HEADER + UMI_ROW + "6,0.6,2,false,false,0,0,0\n",
                    3, "expected 12 comma-separated"),
    "umi non-numeric": ("camera_trajectory.csv", "umi", UMI_HEADER + "5,soon,2,false,false,0,0,0,0,0,0,1\n",
                        2, "'soon'"),
    "umi is_lost": ("camera_trajectory.csv", "umi", UMI_HEADER + "5,0.5,2,maybe,false,0,0,0,0,0,0,1\n",
                    2, "is_lost 'maybe'"),
    "umi non-unit quaternion": ("camera_trajectory.csv", "umi",
                                UMI_HEADER + "5,0.5,2,false,false,0,0,0,0,0,0,0\n",
                                2, "norm"),
    "umi unsorted": ("camera_trajectory.csv", "umi", UMI_HEADER + UMI_ROW + UMI_ROW.replace("0.5", "0.4"),
                     3, "not sorted"),
    "umi duplicate": ("camera_trajectory.csv", "umi", UMI_HEADER + UMI_ROW + UMI_ROW, 3, "duplicate"),
}


@pytest.mark.parametrize("case", MALFORMED, ids=list(MALFORMED))
def test_malformed_files_name_file_and_line(tmp_path, case):
    name, format, text, line, what = MALFORMED[case]
    path = write(tmp_path, name, text)
    with pytest.raises(TrajectoryError, match=what) as err:
        read_trajectory(path, format)
    assert f"{path}:{line}:" in str(err.value)


@pytest.mark.parametrize("format, name, text", [
    ("tum", "a.tum", "# only a comment\n"),
    ("kitti", "a.txt", ""),
    ("colmap", "images.txt", "# header only\n"),
    ("umi", "camera_trajectory.csv", ""),
    ("umi", "camera_trajectory.csv", UMI_HEADER),
])
def test_empty_files_are_errors(tmp_path, format, name, text):
    path = write(tmp_path, name, text)
    with pytest.raises(TrajectoryError, match="empty") as err:
        read_trajectory(path, format)
    assert str(path) in str(err.value)


@pytest.mark.parametrize("format, name, text", [
    ("tum", "a.tum", "0 nan 0 0 0 0 0 1\n0.1 0 0 0 nan 0 0 1\n"),
    ("kitti", "a.txt", " ".join(["nan"] * 12) + "\n"),
    ("umi", "camera_trajectory.csv", UMI_HEADER + "0,0,1,true,false,0,0,0,0,0,0,0\n"),
])
def test_all_invalid_is_an_error(tmp_path, format, name, text):
    path = write(tmp_path, name, text)
    with pytest.raises(TrajectoryError, match="no valid pose") as err:
        read_trajectory(path, format)
    assert str(path) in str(err.value)
