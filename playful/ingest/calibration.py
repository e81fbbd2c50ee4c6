"""Camera intrinsics for visual odometry: read a calibration file, or approximate a GoPro lens.

Sources, in order (:func:`camera_for`):

1. ``--calib FILE``, a JSON file in one of these forms:

   * **OpenCV JSON** (what ``play synth`` writes as ``<stem>.intrinsics.json``)::

         {"width": 640, "height": 480, "model": "pinhole" | "fisheye",
          "camera_matrix": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
          "dist_coeffs": [k1, k2, p1, p2, k3] (pinhole) | [k1, k2, k3, k4] (fisheye)}

     ``width``/``height`` and ``model`` are optional (default: the video's size,
     pinhole). ``distortion_coefficients`` is accepted for ``dist_coeffs``, and a
     matrix may be written the ``cv2.FileStorage`` way ``{"rows", "cols", "data"}``.
   * **Gyroflow lens profile** (``gyroflow/lens_profiles``, what GoPro users have)::

         {"calib_dimension": {"w": 3840, "h": 2160}, "distortion_model": "opencv_fisheye",
          "fisheye_params": {"camera_matrix": [[...]], "distortion_coeffs": [k1, k2, k3, k4]}, ...}

     ``distortion_model`` may be ``opencv_fisheye`` (the default, and what
     ``use_opencv_fisheye`` means) or ``opencv_standard``; other gyroflow models are refused.

2. ``<stem>.intrinsics.json`` next to the first chapter (the synthetic world's file).
3. Otherwise :func:`approximate_camera`, with a warning. For a GoPro video (one
   with a gpmd telemetry track): a GoPro *Wide* lens as an equidistant fisheye
   (``r = f * theta``, no further distortion) whose horizontal field of view is
   ``GOPRO_WIDE_HFOV`` degrees (122 for 4:3 and taller frames, 118 for wider ones
   such as 16:9), principal point at the image centre: within a few degrees of
   gyroflow's HERO5-11 Wide profiles, but not a calibration. For any other video
   (a phone, most action cameras' "linear" modes): a distortion-free pinhole whose
   focal length is ``OTHER_FOCAL_PER_DIAGONAL`` of the image diagonal, a
   26 mm-equivalent lens like a phone's main camera (72 degrees across a 16:9
   frame). A fisheye model on such a video would bend every ray.

A calibration made at another resolution of the same aspect ratio is scaled to
the video (focal lengths and principal point scale with the size; distortion
coefficients of both models act on normalised coordinates and do not change). A
different aspect ratio is an error: that is another sensor crop, not a scaling.
Errors name the file and what is wrong.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["Camera", "CalibrationError", "GOPRO_WIDE_HFOV", "load_calibration", "approximate_camera",
           "camera_for", "find_intrinsics_sidecar"]

GOPRO_WIDE_HFOV = {"4:3": 122.0, "wide": 118.0}  # degrees, equidistant fisheye
OTHER_FOCAL_PER_DIAGONAL = 26.0 / 43.27  # a 26 mm-equivalent lens: focal / diagonal (43.27 mm on full frame)
ASPECT_TOLERANCE = 0.01  # relative difference of w/h that still counts as the same crop
GYROFLOW_MODELS = {"opencv_fisheye": "fisheye", "opencv_standard": "pinhole"}


class CalibrationError(ValueError):
    """A calibration file that cannot be used; the message names the file."""


@dataclass(frozen=True)
class Camera:
    """A camera model in OpenCV's conventions, for images of ``width`` x ``height`` pixels."""

    width: int
    height: int
    K: np.ndarray            # (3, 3)
    dist: np.ndarray         # (k,) pinhole k1 k2 p1 p2 [k3 ...]; fisheye k1..k4
    model: str               # "pinhole" | "fisheye"
    source: str              # the file, or "approximation"

    def scaled(self, width: int, height: int) -> "Camera":
        """The same camera for an image resized to ``width`` x ``height`` (pixel-centre convention)."""
        if (width, height) == (self.width, self.height):
            return self
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, 0] *= sx
        K[0, 1] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return Camera(width, height, K, self.dist, self.model, self.source)

    def normalise(self, pts: np.ndarray) -> np.ndarray:
        """(N, 2) pixel coordinates -> (N, 2) undistorted normalised image coordinates (x/z, y/z)."""
        import cv2

        p = np.asarray(pts, dtype=np.float64).reshape(-1, 1, 2)
        if not len(p):
            return np.zeros((0, 2))
        if self.model == "fisheye":
            d = np.zeros(4) if not len(self.dist) else self.dist[:4]
            out = cv2.fisheye.undistortPoints(p, self.K, d)
        else:
            out = cv2.undistortPoints(p, self.K, self.dist if len(self.dist) else None)
        return out.reshape(-1, 2)

    def project(self, xn: np.ndarray) -> np.ndarray:
        """(N, 2) normalised coordinates -> (N, 2) distorted pixel coordinates."""
        import cv2

        p = np.concatenate([np.asarray(xn, np.float64), np.ones((len(xn), 1))], axis=1).reshape(-1, 1, 3)
        if not len(p):
            return np.zeros((0, 2))
        z = np.zeros(3)
        if self.model == "fisheye":
            d = np.zeros(4) if not len(self.dist) else self.dist[:4]
            out, _ = cv2.fisheye.projectPoints(p, z, z, self.K, d)
        else:
            out, _ = cv2.projectPoints(p, z, z, self.K, self.dist if len(self.dist) else None)
        return out.reshape(-1, 2)

    @property
    def focal(self) -> float:
        return float((self.K[0, 0] + self.K[1, 1]) / 2)


def _matrix(value, path: Path, name: str) -> np.ndarray:
    if isinstance(value, dict) and "data" in value:
        rows, cols = int(value.get("rows", 3)), int(value.get("cols", 3))
        value = np.asarray(value["data"], dtype=np.float64).reshape(rows, cols).tolist()
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise CalibrationError(f"{path}: {name} is not a numeric matrix ({err})") from None
    if m.shape != (3, 3) or not np.all(np.isfinite(m)) or m[0, 0] <= 0 or m[1, 1] <= 0:
        raise CalibrationError(f"{path}: {name} must be a 3x3 matrix with positive fx, fy, got {m.tolist()}")
    return m


def _dist(value, path: Path, name: str, model: str) -> np.ndarray:
    if isinstance(value, dict) and "data" in value:
        value = value["data"]
    try:
        d = np.asarray([] if value is None else value, dtype=np.float64).ravel()
    except (TypeError, ValueError) as err:
        raise CalibrationError(f"{path}: {name} is not a list of numbers ({err})") from None
    if not np.all(np.isfinite(d)):
        raise CalibrationError(f"{path}: {name} has non-finite values")
    if model == "fisheye" and len(d) not in (0, 4):
        raise CalibrationError(f"{path}: fisheye {name} needs 4 coefficients (k1..k4), got {len(d)}")
    if model == "pinhole" and len(d) not in (0, 4, 5, 8, 12, 14):
        raise CalibrationError(f"{path}: pinhole {name} needs 4, 5, 8, 12 or 14 coefficients, got {len(d)}")
    return d


def load_calibration(path: Path, width: int | None = None, height: int | None = None) -> Camera:
    """The camera of a calibration JSON (OpenCV or gyroflow), scaled to ``width`` x ``height`` if given."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise CalibrationError(f"{path}: cannot read the calibration file ({err.strerror or err})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CalibrationError(f"{path}: not a JSON calibration file ({err})") from None
    if not isinstance(data, dict):
        raise CalibrationError(f"{path}: a calibration file must hold a JSON object")
    if "fisheye_params" in data:
        cam = _gyroflow(data, path)
    elif "camera_matrix" in data:
        cam = _opencv(data, path, width, height)
    else:
        raise CalibrationError(f"{path}: neither an OpenCV calibration (camera_matrix) nor a gyroflow "
                               "lens profile (fisheye_params)")
    if width is None or height is None:
        return cam
    if abs(cam.width / cam.height - width / height) > ASPECT_TOLERANCE * (width / height):
        raise CalibrationError(f"{path}: calibrated for {cam.width}x{cam.height}, but the video is {width}x{height}"
                               " (another aspect ratio: a different crop of the sensor)")
    if (cam.width, cam.height) != (width, height):
        log.info("%s: calibration %dx%d scaled to %dx%d", path, cam.width, cam.height, width, height)
    return cam.scaled(width, height)


def _size(value, path: Path, what: str) -> int:
    try:
        v = int(value)
    except (TypeError, ValueError):
        raise CalibrationError(f"{path}: {what} must be a positive whole number, got {value!r}") from None
    if v <= 0:
        raise CalibrationError(f"{path}: {what} must be a positive whole number, got {value!r}")
    return v


def _opencv(data: dict, path: Path, width: int | None, height: int | None) -> Camera:
    model = data.get("model", data.get("distortion_model", "pinhole"))
    model = {"plumb_bob": "pinhole", "equidistant": "fisheye", "radtan": "pinhole"}.get(model, model)
    if model not in ("pinhole", "fisheye"):
        raise CalibrationError(f"{path}: unknown camera model {model!r}; valid: pinhole, fisheye")
    K = _matrix(data["camera_matrix"], path, "camera_matrix")
    dist_key = next((k for k in ("dist_coeffs", "distortion_coefficients", "distortion_coeffs") if k in data), None)
    dist = _dist(data.get(dist_key), path, dist_key or "dist_coeffs", model)
    w = data.get("width", data.get("image_width", width))
    h = data.get("height", data.get("image_height", height))
    if w is None or h is None:
        raise CalibrationError(f"{path}: no width/height in the file and no video size to assume")
    return Camera(_size(w, path, "width"), _size(h, path, "height"), K, dist, model, str(path))


def _gyroflow(data: dict, path: Path) -> Camera:
    model_name = data.get("distortion_model") or ("opencv_standard" if data.get("use_opencv_standard")
                                                  else "opencv_fisheye")
    model = GYROFLOW_MODELS.get(model_name)
    if model is None:
        raise CalibrationError(f"{path}: gyroflow distortion_model {model_name!r} is not supported; "
                               f"valid: {', '.join(GYROFLOW_MODELS)}")
    params = data["fisheye_params"]
    if not isinstance(params, dict) or "camera_matrix" not in params:
        raise CalibrationError(f"{path}: gyroflow fisheye_params needs camera_matrix and distortion_coeffs")
    K = _matrix(params["camera_matrix"], path, "fisheye_params.camera_matrix")
    dist = _dist(params.get("distortion_coeffs"), path, "fisheye_params.distortion_coeffs", model)
    dim = data.get("calib_dimension")
    if not isinstance(dim, dict) or "w" not in dim or "h" not in dim:
        raise CalibrationError(f"{path}: gyroflow lens profile without calib_dimension {{w, h}}")
    stretch = float(data.get("input_horizontal_stretch") or 1.0)
    if abs(stretch - 1.0) > 1e-6:
        raise CalibrationError(f"{path}: input_horizontal_stretch {stretch} (anamorphic) is not supported")
    return Camera(_size(dim["w"], path, "calib_dimension.w"), _size(dim["h"], path, "calib_dimension.h"),
                  K, dist, model, str(path))


def approximate_camera(width: int, height: int, gopro: bool = True) -> Camera:
    """GoPro Wide as an equidistant fisheye, or (``gopro`` false) a 26 mm-equivalent pinhole
    (see the module docstring); logs nothing."""
    if not gopro:
        f = OTHER_FOCAL_PER_DIAGONAL * float(np.hypot(width, height))
        K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
        return Camera(width, height, K, np.zeros(0), "pinhole", "approximation")
    hfov = GOPRO_WIDE_HFOV["4:3"] if width / height <= 4 / 3 + 0.01 else GOPRO_WIDE_HFOV["wide"]
    f = (width / 2) / np.radians(hfov / 2)
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    return Camera(width, height, K, np.zeros(4), "fisheye", "approximation")


def find_intrinsics_sidecar(video_paths: Sequence[Path]) -> Path | None:
    """``<stem>.intrinsics.json`` next to the first chapter, if present."""
    first = Path(video_paths[0])
    p = first.with_name(first.stem + ".intrinsics.json")
    return p if p.is_file() else None


def camera_for(video_paths: Sequence[Path], width: int, height: int, calib: Path | None = None,
               gopro: bool = True) -> Camera:
    """The camera of a recording whose frames are ``width`` x ``height`` (as displayed); ``gopro``:
    whether the video is a GoPro's (it has a gpmd track), for the approximation."""
    if calib is not None:
        return load_calibration(calib, width, height)
    found = find_intrinsics_sidecar(video_paths)
    if found is not None:
        return load_calibration(found, width, height)
    cam = approximate_camera(width, height, gopro)
    what = ("no --calib and no intrinsics file; assuming a GoPro Wide lens (equidistant fisheye" if gopro else
            "no --calib, no intrinsics file and no GoPro telemetry; assuming a 26 mm-equivalent lens like a "
            "phone's (pinhole")
    log.warning("%s: %s, %.0f px focal length at %dx%d). Pass --calib for accurate poses.", video_paths[0], what,
                cam.focal, width, height)
    return cam
