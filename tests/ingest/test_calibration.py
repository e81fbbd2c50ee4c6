"""Camera intrinsics for VO: OpenCV and gyroflow JSON, scaling, the GoPro approximation, errors."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from playful.ingest.calibration import (
    GOPRO_WIDE_HFOV,
    CalibrationError,
    approximate_camera,
    camera_for,
    load_calibration,
)
from playful.synth.scene import Intrinsics

# The shape of a gyroflow lens profile (gyroflow/lens_profiles, e.g. GoPro HERO8 Wide 4:3), values made up.
GYROFLOW = {
    "name": "GoPro_HERO8 Black_Wide_4by3", "note": "", "calibrated_by": "test", "camera_brand": "GoPro",
    "camera_model": "HERO8 Black", "lens_model": "Wide", "camera_setting": "",
    "calib_dimension": {"w": 4000, "h": 3000},
    "orig_dimension": {"w": 4000, "h": 3000}, "output_dimension": {"w": 4000, "h": 3000}, "frame_readout_time": 15.0,
    "gyro_lpf": None, "input_horizontal_stretch": 1.0, "input_vertical_stretch": 1.0, "num_images": 12,
    "fps": 29.97, "crop": None, "official": False, "asymmetrical": False,
    "fisheye_params": {"RMS_error": 0.5,
                       "camera_matrix": [[1880.0, 0.0, 2010.0], [0.0, 1875.0, 1498.0], [0.0, 0.0, 1.0]],
                       "distortion_coeffs": [0.04, 0.02, -0.01, 0.003], "radial_distortion_limit": None},
    "identifier": "", "calibrator_version": "1.5.4", "date": "2023-01-01", "compatible_settings": [],
    "sync_settings": None, "distortion_model": "opencv_fisheye", "digital_lens": None, "digital_lens_params": None,
    "interpolations": None, "focal_length": None, "crop_factor": None, "global_shutter": False,
}


def write(tmp_path, name, data) -> object:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def test_reads_the_synth_intrinsics_json(tmp_path):
    intr = Intrinsics.from_fov(640, 480, 90.0)
    cam = load_calibration(write(tmp_path, "GX010001.intrinsics.json", intr.to_json()))
    assert cam.model == "pinhole" and (cam.width, cam.height) == (640, 480)
    assert np.allclose(cam.K, intr.K) and len(cam.dist) == 0
    half = load_calibration(tmp_path / "GX010001.intrinsics.json", 320, 240)
    # pixel-centre convention: (cx + 0.5) * s - 0.5
    assert half.K[0, 0] == pytest.approx(intr.fx / 2) and half.K[0, 2] == pytest.approx((intr.cx + 0.5) / 2 - 0.5)
    pts = np.array([[10.0, 20.0], [320.0, 240.0], [600.0, 400.0]])
    xn = cam.normalise(pts)
    assert np.allclose(xn, (pts - [intr.cx, intr.cy]) / intr.fx)
    assert np.allclose(cam.project(xn), pts)


def test_reads_opencv_fisheye_and_filestorage_matrices(tmp_path):
    data = {"width": 640, "height": 480, "model": "fisheye",
            "camera_matrix": {"type_id": "opencv-matrix", "rows": 3, "cols": 3, "dt": "d",
                              "data": [300.0, 0, 319.5, 0, 300.0, 239.5, 0, 0, 1]},
            "distortion_coefficients": {"rows": 1, "cols": 4, "data": [0.05, -0.01, 0.002, 0.0]}}
    cam = load_calibration(write(tmp_path, "fish.json", data))
    assert cam.model == "fisheye" and np.allclose(cam.dist, [0.05, -0.01, 0.002, 0.0])
    pts = np.array([[5.0, 5.0], [319.5, 239.5], [630.0, 100.0]])
    assert np.allclose(cam.project(cam.normalise(pts)), pts, atol=1e-3)  # undistort then distort: round trip


def test_reads_a_gyroflow_lens_profile_and_scales_it(tmp_path):
    path = write(tmp_path, "GoPro_HERO8.json", GYROFLOW)
    cam = load_calibration(path)
    assert cam.model == "fisheye" and (cam.width, cam.height) == (4000, 3000) and cam.source == str(path)
    assert np.allclose(cam.dist, [0.04, 0.02, -0.01, 0.003])
    small = load_calibration(path, 640, 480)
    assert small.K[0, 0] == pytest.approx(1880.0 * 640 / 4000) and small.K[1, 1] == pytest.approx(1875.0 * 480 / 3000)
    assert np.allclose(small.dist, cam.dist)  # distortion acts on normalised coordinates
    standard = dict(GYROFLOW, distortion_model="opencv_standard",
                    fisheye_params=dict(GYROFLOW["fisheye_params"], distortion_coeffs=[0.1, -0.05, 0.0, 0.0, 0.01]))
    assert load_calibration(write(tmp_path, "std.json", standard)).model == "pinhole"


@pytest.mark.parametrize("content, message", [
    ("{not json", "not a JSON calibration file"),
    ("[1, 2]", "must hold a JSON object"),
    ({"fx": 1}, "neither an OpenCV calibration"),
    ({"width": 640, "height": 480, "camera_matrix": [[1, 0], [0, 1]]}, "camera_matrix must be a 3x3"),
    ({"width": 640, "height": 480, "camera_matrix": [[0, 0, 1], [0, 1, 1], [0, 0, 1]]}, "positive fx"),
    ({"width": 640, "height": 480, "model": "fisheye", "camera_matrix": [[1, 0, 1], [0, 1, 1], [0, 0, 1]],
      "dist_coeffs": [0.1, 0.2]}, "needs 4 coefficients"),
    ({"width": 640, "height": 480, "model": "omni", "camera_matrix": [[1, 0, 1], [0, 1, 1], [0, 0, 1]]},
     "unknown camera model 'omni'"),
    (dict(GYROFLOW, distortion_model="poly3"), "distortion_model 'poly3' is not supported"),
    ({k: v for k, v in GYROFLOW.items() if k != "calib_dimension"}, "without calib_dimension"),
])
def test_malformed_calibration_names_the_file(tmp_path, content, message):
    path = write(tmp_path, "bad_calib.json", content)
    with pytest.raises(CalibrationError, match=message) as err:
        load_calibration(path, 640, 480)
    assert str(path) in str(err.value)


def test_another_aspect_ratio_is_refused(tmp_path):
    path = write(tmp_path, "wide.json", GYROFLOW)  # 4:3
    with pytest.raises(CalibrationError, match=r"wide.json: calibrated for 4000x3000, but the video is 1920x1080"):
        load_calibration(path, 1920, 1080)
    with pytest.raises(CalibrationError, match="missing.json: cannot read"):
        load_calibration(tmp_path / "missing.json")


def test_fallback_is_a_documented_gopro_approximation_with_a_warning(tmp_path, caplog):
    cam = approximate_camera(640, 480)
    assert cam.model == "fisheye" and cam.source == "approximation"
    assert cam.K[0, 0] == pytest.approx(320 / np.radians(GOPRO_WIDE_HFOV["4:3"] / 2))
    assert approximate_camera(1920, 1080).K[0, 0] == pytest.approx(960 / np.radians(GOPRO_WIDE_HFOV["wide"] / 2))
    video = tmp_path / "GX010001.MP4"
    with caplog.at_level(logging.WARNING):
        assert camera_for([video], 640, 480).source == "approximation"
    assert "no --calib" in caplog.text and "GX010001.MP4" in caplog.text
    # a video without GoPro telemetry: a phone-like 26 mm-equivalent pinhole, 72 deg across 16:9
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        other = camera_for([tmp_path / "phone.mp4"], 1920, 1080, gopro=False)
    assert (other.model, other.source, len(other.dist)) == ("pinhole", "approximation", 0)
    assert 2 * np.degrees(np.arctan(960 / other.focal)) == pytest.approx(71.9, abs=0.1)
    assert "phone.mp4" in caplog.text and "no GoPro telemetry" in caplog.text
    # the synthetic world's sidecar is found next to the video; --calib wins over it
    write(tmp_path, "GX010001.intrinsics.json", Intrinsics.from_fov(640, 480, 90.0).to_json())
    assert camera_for([video], 320, 240).model == "pinhole"
    assert camera_for([video], 320, 240, write(tmp_path, "g.json", GYROFLOW)).model == "fisheye"
