"""What the images alone say: edge normals through the lens, and the essential matrix's rotation against PnP's."""

from __future__ import annotations

import numpy as np

from playful.geometry import matrix_to_rotvec, rotvec_to_matrix
from playful.ingest.calibration import Camera, approximate_camera
from playful.ingest.vo import VOTuning
from playful.ingest.vo.frames import Frame
from playful.ingest.vo.solvers import project
from playful.ingest.vo.options import Thresholds
from playful.ingest.vo.vision import nearest_rotation, normalised_normals, refined_rotation


def test_edge_normals_turn_with_the_lens_into_normalised_coordinates():
    """A straight 3D edge is a curve in a fisheye image but a straight line in normalised
    coordinates: the normal the tracker measures in pixels must come out across that line."""
    K = np.array([[160.0, 0, 160], [0, 160.0, 120], [0, 0, 1]])
    cam = Camera(320, 240, K, np.array([0.05, -0.02, 0.004, -0.001]), "fisheye", "test")
    a, d = np.array([-1.2, -0.6, 1.0]), np.array([1.0, 0.3, 0.4])  # the edge: a + s d, camera frame
    s = np.linspace(0.2, 2.2, 7)
    line = a + s[:, None] * d
    pts = cam.project(line[:, :2] / line[:, 2:])
    ahead, behind = a + (s + 1e-4)[:, None] * d, a + (s - 1e-4)[:, None] * d
    tangent_px = cam.project(ahead[:, :2] / ahead[:, 2:]) - cam.project(behind[:, :2] / behind[:, 2:])
    tangent_px /= np.linalg.norm(tangent_px, axis=1, keepdims=True)
    normal_px = np.stack([tangent_px[:, 1], -tangent_px[:, 0]], 1)
    xn = cam.normalise(pts)
    normals = normalised_normals(cam, pts, xn, normal_px)
    along = ahead[:, :2] / ahead[:, 2:] - behind[:, :2] / behind[:, 2:]  # the line in normalised coordinates
    along /= np.linalg.norm(along, axis=1, keepdims=True)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)
    assert np.abs(np.sum(normals * along, axis=1)).max() < 2e-3  # across the line, to 0.1 deg
    assert np.abs(np.sum(normal_px * along, axis=1)).max() > 0.05  # the pixel normal itself is not
    assert not normalised_normals(cam, pts, xn, np.zeros_like(pts)).any()


def test_the_essential_matrix_rotation_replaces_a_pnp_rotation_only_near_it():
    """A PnP rotation is replaced by the rotation of the essential matrix to the last keyframe, of E's
    two rotations the one near PnP's, where they agree within ``e_agree_deg``."""
    rng = np.random.default_rng(3)
    tuning = VOTuning()
    cam = approximate_camera(320, 240)
    th = Thresholds.for_camera(cam, tuning, tuning.init_px_no_imu, tuning.min_landmarks_no_imu)
    X = rng.uniform([-2, -1.5, 3], [2, 1.5, 6], (80, 3))
    R1, C1 = np.eye(3), np.zeros(3)
    R2, C2 = rotvec_to_matrix(np.radians([1.0, 4.0, 0.5])), np.array([0.25, 0.02, 0.05])
    ids = np.arange(80)
    keyframe = Frame(0.0, ids, project(R1, C1, X)[0], None, R=R1, C=C1, valid=True)
    fr = Frame(0.1, ids, project(R2, C2, X)[0], None)

    def angle(A, B):
        return float(np.degrees(np.linalg.norm(matrix_to_rotvec(A.T @ B))))

    inl = np.ones(80, bool)
    for off_deg, replaced in ((1.0, True), (2.5, True), (4.0, False)):
        R_pnp = R2 @ rotvec_to_matrix(np.radians([0.0, off_deg, 0.0]))
        R, C, _ = refined_rotation(keyframe, fr, R_pnp, C2 + 0.01, inl, X, fr.xn, th, tuning, 0, False)
        if replaced:
            assert angle(R, R2) < 0.01 and np.linalg.norm(C - C2) < 1e-3, off_deg
        else:
            np.testing.assert_array_equal(R, R_pnp)


def test_the_nearest_rotation_to_a_homography_of_either_sign():
    R = rotvec_to_matrix(np.radians([3.0, -2.0, 10.0]))
    for H in (2.5 * R, -0.7 * R):
        np.testing.assert_allclose(nearest_rotation(H), R, atol=1e-12)
