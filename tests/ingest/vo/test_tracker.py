"""KLT feature tracks (playful.ingest.vo.tracker): sub-pixel motion, rotation prediction, detection, pacing."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from playful.geometry import rotvec_to_matrix
from playful.ingest.calibration import approximate_camera
from playful.ingest.vo import VOTuning
from playful.ingest.vo.solvers import bearing
from playful.ingest.vo.tracker import Tracker, edge_normals

W, H = 320, 240


def scene(seed: int = 0, contrast: float = 1.0) -> np.ndarray:
    """Blurred noise: corners everywhere, like a cluttered room, at a chosen contrast around mid-grey."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (H * 2, W * 2)).astype(np.float32), (0, 0), 2.5)
    img = (img - img.mean()) / img.std() * 40 * contrast + 128
    return np.clip(img, 0, 255).astype(np.uint8)


def shifted(img: np.ndarray, dx: float, dy: float) -> np.ndarray:
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def crop(img: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(img[H // 2:H // 2 + H, W // 2:W // 2 + W])


def rotated_view(cam, big: np.ndarray, R21: np.ndarray) -> np.ndarray:
    """What the camera sees after turning by R21 (X2 = R21 X1) in a scene at infinity, same lens."""
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    p2 = np.stack([xx.ravel(), yy.ravel()], 1)
    y1 = bearing(cam.normalise(p2)) @ R21  # rows: R21^T y2
    p1 = cam.project(y1[:, :2] / y1[:, 2:3])
    # the first view is the centre crop of ``big``; look the turned view up in the same big image
    mx = (p1[:, 0] + W // 2).reshape(H, W).astype(np.float32)
    my = (p1[:, 1] + H // 2).reshape(H, W).astype(np.float32)
    return cv2.remap(big, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


@pytest.fixture
def cam():
    return approximate_camera(W, H)


@pytest.mark.parametrize("fast,window", [(False, 15), (True, 11)])
def test_subpixel_shift_is_followed_and_ids_kept(cam, fast, window):
    big = scene()
    tr = Tracker(cam, None, 200, window=window, fast=fast)
    ids0, p0 = tr.track(crop(big))
    assert len(ids0) >= 150
    ids1, p1 = tr.track(crop(shifted(big, 2.3, -1.7)))
    common, i0, i1 = np.intersect1d(ids0, ids1, return_indices=True)
    assert len(common) >= 0.9 * len(ids0)
    motion = p1[i1] - p0[i0]
    assert np.allclose(np.median(motion, axis=0), [2.3, -1.7], atol=0.05)
    assert np.percentile(np.linalg.norm(motion - [2.3, -1.7], axis=1), 90) < 0.2


@pytest.mark.parametrize("fast", [False, True])
def test_corners_stay_out_of_the_mask_and_apart(cam, fast):
    tr = Tracker(cam, (0.25, 0.5, 0.75, 1.0), 200, fast=fast)
    _, p = tr.track(crop(scene(1)))
    assert len(p) >= 100
    assert not np.any((p[:, 0] >= 80) & (p[:, 0] < 240) & (p[:, 1] >= 120))
    d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(len(p)) * 1e9
    assert d.min() >= tr.min_dist * 0.99


def test_low_contrast_view_still_gives_corners(cam):
    """FAST's threshold is absolute: on a dim, plain view it lowers, else Shi-Tomasi takes over."""
    plain = crop(scene(2, contrast=0.06))  # about +-2 grey levels
    assert plain.std() < 4
    tr = Tracker(cam, None, 200, fast=True)
    _, p = tr.track(plain)
    assert len(p) >= 100


def test_imu_rotation_predicts_motion_through_a_fast_turn(cam):
    big = scene(3)
    R21 = rotvec_to_matrix(np.radians([2.0, 24.0, 1.0]))  # a fast pan: points move about 60 px
    turned = rotated_view(cam, big, R21)

    def follow(R):
        tr = Tracker(cam, None, 200, window=11, fast=True)
        ids0, p0 = tr.track(crop(big))
        ids1, p1 = tr.track(turned, R)
        _, i0, i1 = np.intersect1d(ids0, ids1, return_indices=True)
        y = bearing(cam.normalise(p0[i0])) @ R21.T
        truth = cam.project(y[:, :2] / y[:, 2:3])
        err = np.linalg.norm(p1[i1] - truth, axis=1)
        return len(i0) / len(ids0), err

    survived, err = follow(R21)
    assert survived > 0.6 and np.median(err) < 0.3
    survived_blind, err_blind = follow(None)
    assert survived_blind < 0.5 * survived or np.median(err_blind) > 1.0


def test_frames_between_kept_ones_are_wanted_only_after_a_hard_interval(cam):
    big = scene(4)
    tr = Tracker(cam, None, 200, dense=False)
    tr.track(crop(big))
    assert tr.wants(True)
    tr.track(crop(shifted(big, 1.0, 0.0)))  # kept frame, easy motion: nothing in between is needed
    assert not tr.wants(False)
    tr.track(crop(shifted(big, 2.0, 0.0)))
    tr.track(crop(shifted(big, 14.0, 0.0)))  # a jump the prediction (last velocity: 1 px) did not foresee
    assert tr.wants(False)
    tr.track(crop(shifted(big, 15.0, 0.0)), kept=False)  # an in-between frame leaves the judgement ...
    assert tr.wants(False)
    tr.track(crop(shifted(big, 16.0, 0.0)))  # ... to the next kept frame, and its interval was hard too
    assert tr.wants(False)                   # (the prediction from the 12 px jump overshot by 11 px)
    tr.track(crop(shifted(big, 17.0, 0.0)))
    assert not tr.wants(False)
    assert Tracker(cam, None, 200, dense=True).wants(False)


def test_a_plain_view_is_not_searched_for_corners_every_frame(cam):
    img = np.full((H, W), 120, np.uint8)
    for x, y in np.random.default_rng(5).uniform([20, 20], [W - 20, H - 20], (25, 2)):
        cv2.circle(img, (int(x), int(y)), 3, 255, -1)  # 25 blobs: far fewer corners than wanted
    tuning = VOTuning()
    tr = Tracker(cam, None, 200, fast=True, redetect_frames=tuning.redetect_frames)
    for _ in range(9):
        tr.track(img)
    assert 0 < len(tr.pts) < tuning.replenish * 200
    assert tr.detections == 1 + 8 // tuning.redetect_frames


def edge_scene(angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """A plain room's view: a bright face whose edge crosses the image at ``angle_deg`` (antialiased,
    rendered 4x larger), a dark wedge cut out of it (two corners), and a cluttered patch. Also the
    edge's unit normal."""
    n = np.array([-np.sin(np.radians(angle_deg)), np.cos(np.radians(angle_deg))])
    yy, xx = (np.mgrid[0:H * 4, 0:W * 4] + 0.5) / 4
    img = np.where((xx - 160) * n[0] + (yy - 120) * n[1] > 0, 200.0, 70.0)
    img[(xx > 230) & (xx < 280) & (yy > 170) & (yy < 210)] = 30.0
    img = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)
    img[10:70, 10:90] = scene(6)[10:70, 10:90]
    return np.clip(img, 0, 255).astype(np.uint8), n


@pytest.mark.parametrize("angle", [0.0, 25.0, 45.0, 70.0])
def test_edge_normals_lie_across_straight_edges_only(angle):
    img, n = edge_scene(angle)
    along = np.array([n[1], -n[0]])
    on_edge = np.array([160.0, 120.0]) + np.outer([-60, -30, 30, 60], along)
    corners = np.array([[230.0, 170.0], [280.0, 210.0]])
    clutter = np.array([[30.0, 30.0], [50.0, 40.0], [70.0, 55.0]])
    normals = edge_normals(img, np.concatenate([on_edge, corners, clutter]))
    cos = np.abs(normals[:4] @ n)  # the sign of a normal carries no meaning
    assert np.all(cos > np.cos(np.radians(1.0))), np.degrees(np.arccos(np.minimum(cos, 1)))
    assert not np.any(normals[4:]), normals[4:]


def test_the_tracker_without_imu_gives_its_points_edge_normals(cam):
    img, n = edge_scene(25.0)
    plain = Tracker.for_vo(cam, None, imu=False)
    ids, pts = plain.track(img)
    assert plain.normals.shape == (len(ids), 2)
    np.testing.assert_array_equal(plain.normals, edge_normals(img, pts))
    with_imu = Tracker.for_vo(cam, None, imu=True)
    ids, _ = with_imu.track(img)
    assert len(ids) and with_imu.normals.shape == (0, 2)  # with IMU they are not needed: not computed
