"""Which visual odometry for which input: :func:`make_odometry`.

Two strategies share one life cycle (``lifecycle.Odometry``: the tracker, the map, the scale
prior, the initialisation and the state) and differ in where rotations come from:

- :class:`~playful.ingest.vo.imu_aided.ImuAidedOdometry`: from the IMU (CORI, CORI x IORI or
  integrated GYRO), translations from the images;
- :class:`~playful.ingest.vo.visual_only.VisualOnlyOdometry`: everything from the images,
  refined by bundle adjustment.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from playful.ingest.vo.imu_aided import ImuAidedOdometry
from playful.ingest.vo.lifecycle import Odometry
from playful.ingest.vo.options import VOOptions
from playful.ingest.vo.visual_only import VisualOnlyOdometry

__all__ = ["make_odometry"]


def make_odometry(camera, options: VOOptions = VOOptions(),
                  imu_rotation: Callable[[float], np.ndarray | None] | None = None) -> Odometry:
    """The odometry for ``camera``: IMU-aided where ``imu_rotation`` (time s -> camera-to-world, None in
    a gap) is given and ``options.use_imu`` is on, else vision-only."""
    if imu_rotation is not None and options.use_imu:
        return ImuAidedOdometry(camera, options, imu_rotation)
    return VisualOnlyOdometry(camera, options)
