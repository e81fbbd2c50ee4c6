"""make_odometry: the strategy follows the rotation source, and the options reach the tracker."""

from __future__ import annotations

import numpy as np
import pytest

from playful.ingest.calibration import approximate_camera
from playful.ingest.vo import ImuAidedOdometry, VisualOnlyOdometry, VOOptions, make_odometry
from tests.ingest.vo.helpers import textured


@pytest.mark.parametrize(("rotation", "use_imu", "kind"), [(True, True, ImuAidedOdometry),
                                                          (True, False, VisualOnlyOdometry),
                                                          (False, True, VisualOnlyOdometry)])
def test_the_strategy_follows_the_rotation_source(rotation, use_imu, kind):
    vo = make_odometry(approximate_camera(320, 240), VOOptions(use_imu=use_imu),
                       (lambda t: np.eye(3)) if rotation else None)
    assert type(vo) is kind and vo.imu is (kind is ImuAidedOdometry)
    assert vo.tracker.edges is (kind is VisualOnlyOdometry)  # the refinement's edge normals
    vo.close()


def test_no_feature_is_tracked_inside_the_grabber_mask():
    cam = approximate_camera(320, 240)
    vo = make_odometry(cam, VOOptions(mask=(0.25, 0.5, 0.75, 1.0)))
    img = textured(np.random.default_rng(1))[:240, :320].copy()
    vo.add(img, 0.0)
    vo.add(np.roll(img, 2, axis=1), 0.1)
    x, y = vo.tracker.pts[:, 0], vo.tracker.pts[:, 1]
    assert len(x) > 50
    assert not np.any((x >= 80) & (x < 240) & (y >= 120))
    unmasked = make_odometry(cam, VOOptions(mask=None))
    unmasked.add(img, 0.0)
    pts = unmasked.tracker.pts
    assert np.any((pts[:, 0] >= 80) & (pts[:, 0] < 240) & (pts[:, 1] >= 120))
    vo.close()
    unmasked.close()


def test_a_frame_of_another_size_is_refused():
    vo = make_odometry(approximate_camera(320, 240))
    with pytest.raises(ValueError, match="does not match the camera 240x320"):
        vo.add(np.zeros((120, 160), np.uint8), 0.0)
    vo.close()
