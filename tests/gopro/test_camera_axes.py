"""The GoPro axis convention, checked on the real files."""

from __future__ import annotations


import av
import cv2
import numpy as np
import pytest

from playful import geometry
from playful.gopro import camera_axes, gpmf
from playful.gopro.telemetry import (
    Payload, decode_payloads, read_telemetry)

FILES = ("karma.mp4", "max-heromode.mp4")



def test_accelerometer_at_rest_points_up(gopro_dir):
    for name in FILES:
        accl = read_telemetry(gopro_dir / name).series["ACCL"]
        mean = camera_axes.imu_to_opencv(accl.values).mean(0)
        assert mean[1] < -9.0 and abs(mean[0]) < 1.0 and abs(mean[2]) < 1.5, (name, mean)


def test_grav_is_low_passed_accelerometer_in_opencv(gopro_dir):
    s = read_telemetry(gopro_dir / "max-heromode.mp4").series
    accl = camera_axes.imu_to_opencv(s["ACCL"].values)
    lp = np.array([accl[np.abs(s["ACCL"].times - t) < 0.25].mean(0) for t in s["GRAV"].times])
    down = -lp / np.linalg.norm(lp, axis=1, keepdims=True)
    grav = camera_axes.grav_to_opencv(s["GRAV"].values)
    assert np.degrees(np.arccos(np.clip((down * grav).sum(1), -1, 1))).mean() < 2.5
    assert grav.mean(0)[1] > 0.98  # upright camera: gravity along +y (down)


def test_cori_is_world_to_camera_in_opencv_axes(gopro_dir):
    s = read_telemetry(gopro_dir / "max-heromode.mp4").series
    q_wc = camera_axes.cori_to_world_from_camera(s["CORI"].values)
    r_wc = geometry.quat_to_matrix(q_wc)
    grav = camera_axes.grav_to_opencv(s["GRAV"].values)
    g_world = r_wc[0] @ grav[0]
    predicted = np.einsum("nji,j->ni", r_wc, g_world)  # R_cw g_w
    err = np.degrees(np.arccos(np.clip((predicted * grav).sum(1), -1, 1)))
    assert err.mean() < 2.5 and err.max() < 4.0
    wrong = np.einsum("nij,j->ni", r_wc, g_world)  # the opposite convention
    assert np.degrees(np.arccos(np.clip((wrong * grav).sum(1), -1, 1))).max() > 15


def test_cori_matches_integrated_gyro(gopro_dir):
    s = read_telemetry(gopro_dir / "max-heromode.mp4").series
    gyro, cori = s["GYRO"], s["CORI"]
    w = camera_axes.imu_to_opencv(gyro.values)
    dt = np.diff(gyro.times, append=2 * gyro.times[-1] - gyro.times[-2])
    r_cw = geometry.quat_to_matrix(geometry.wxyz_to_xyzw(cori.values[0]))
    k, errs = 0, []
    for i in range(1, len(cori.times)):
        while k < len(gyro.times) and gyro.times[k] < cori.times[i]:
            if gyro.times[k] >= cori.times[0]:
                r_cw = geometry.rotvec_to_matrix(-w[k] * dt[k]) @ r_cw  # dR_cw = -[w] R_cw
            k += 1
        q = cori.values[i] / np.linalg.norm(cori.values[i])
        ref = geometry.quat_to_matrix(geometry.wxyz_to_xyzw(q))
        errs.append(np.degrees(np.linalg.norm(geometry.matrix_to_rotvec(ref.T @ r_cw))))
    assert np.mean(errs) < 0.5 and np.max(errs) < 2.0


def test_karma_forward_acceleration_is_minus_y(gopro_dir):
    """Drone log (LNED velocity, ATTD yaw) vs the camera accelerometer's forward axis."""
    s = read_telemetry(gopro_dir / "karma.mp4").series
    lned, attd, accl = s["LNED"].values, s["ATTD"].values, s["ACCL"]
    yaw = np.interp(lned[:, 0], attd[:, 0], np.unwrap(attd[:, 3]))
    a_north, a_east = np.gradient(lned[:, 4], lned[:, 0]), np.gradient(lned[:, 5], lned[:, 0])
    a_forward = a_north * np.cos(yaw) + a_east * np.sin(yaw)
    cv = camera_axes.imu_to_opencv(accl.values)
    z = np.array([cv[np.abs(accl.times - t) < 0.3, 2].mean() for t in s["LNED"].times])
    slope = np.polyfit(a_forward, z, 1)[0]
    assert np.corrcoef(a_forward, z)[0, 1] > 0.9 and 0.8 < slope < 1.25


@pytest.mark.slow
def test_yaw_gyro_moves_the_image_sideways(gopro_dir):
    """HERO5 on a gimbal: image x-flow = -f * gyro_y (OpenCV), f > 0."""
    path = gopro_dir / "karma.mp4"
    with av.open(str(path)) as c:
        frames = [(float(f.pts * f.time_base), f.to_ndarray(format="gray")[::2, ::2])
                  for f in c.decode(video=0)]
    gyro = read_telemetry(path).series["GYRO"]
    flow, rate = [], []
    for (t0, a), (t1, b) in zip(frames[:-1], frames[1:]):
        p0 = cv2.goodFeaturesToTrack(a, 200, 0.01, 5)
        p1, ok, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None)
        m, _ = cv2.estimateAffinePartial2D(p0[ok == 1], p1[ok == 1])
        flow.append(m[0, 2] / (t1 - t0))
        near = np.abs(gyro.times - (t0 + t1) / 2) < 0.02
        rate.append(camera_axes.imu_to_opencv(gyro.values[near]).mean(0))
    rate = np.array(rate)
    assert np.corrcoef(flow, rate[:, 1])[0, 1] < -0.85  # dx/dt = -f * w_y


def test_raw_order_for_files_without_orin(raw_payloads):
    """imu_to_opencv(raw, raw_order=ORIN) equals the mapping of the reference's ORIN output."""
    raw = raw_payloads["hero6+ble"]
    decoded = decode_payloads([Payload(0.0, 1.0, raw)])["ACCL"].values
    strm = [c for c in gpmf.parse(raw)[0].children if c.find("ACCL")][0]
    unscaled = gpmf.decode_numeric(strm.find("ACCL")) / 418
    np.testing.assert_allclose(camera_axes.imu_to_opencv(unscaled, raw_order="YxZ"),
                               camera_axes.imu_to_opencv(decoded), atol=1e-12)
    with pytest.raises(ValueError, match="raw_order"):
        camera_axes.imu_to_opencv(unscaled, raw_order="XY")


def test_writer_side_inverses():
    rng = np.random.default_rng(3)
    v = rng.normal(size=(5, 3))
    np.testing.assert_allclose(camera_axes.imu_to_opencv(camera_axes.opencv_to_imu(v)), v)
    q = geometry.quat_normalize(rng.normal(size=(5, 4)))
    cori = camera_axes.cori_from_world_from_camera(q)
    np.testing.assert_allclose(camera_axes.cori_to_world_from_camera(cori), q, atol=1e-12)
    # upright camera at rest: +g along GoPro Z, the first of (Z, X, Y)
    np.testing.assert_allclose(camera_axes.opencv_to_imu([[0.0, -9.8, 0.0]]), [[9.8, 0, 0]])
