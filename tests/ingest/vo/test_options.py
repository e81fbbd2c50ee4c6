"""VOTuning: one frozen set of figures, checked, and VOOptions carrying it to every part."""

from __future__ import annotations

import dataclasses

import pytest

from playful.ingest.calibration import approximate_camera
from playful.ingest.vo import VOOptions, VOTuning, make_odometry


def test_tuning_is_frozen_and_every_options_has_its_own_default():
    tuning = VOTuning()
    with pytest.raises(dataclasses.FrozenInstanceError):
        tuning.ransac_px = 2.0
    assert VOOptions().tuning == tuning and VOOptions(tuning=VOTuning(ba_window=30)).tuning.ba_window == 30


@pytest.mark.parametrize(("change", "named"), [({"ransac_px": -1.0}, "VOTuning.ransac_px"),
                                                ({"min_tracks": "15"}, "VOTuning.min_tracks"),
                                                ({"ba_overlap": 60}, "VOTuning.ba_overlap"),
                                                ({"local_ba_held": 20}, "VOTuning.local_ba_held"),
                                                ({"init_ease_s": 3.0}, "VOTuning.init_ease_s"),
                                                ({"init_ease_to": 0.0}, "VOTuning.init_ease_to")])
def test_a_bad_figure_is_named(change, named):
    with pytest.raises(ValueError, match=named):
        VOTuning(**change)


@pytest.mark.parametrize("imu", [True, False])
def test_the_tuning_reaches_the_parts(imu):
    tuning = VOTuning(ba_window=30, ba_overlap=10, hard_px=3.0, min_tracks=20, init_px=8.0, init_px_no_imu=12.0)
    vo = make_odometry(approximate_camera(320, 240), VOOptions(use_imu=imu, tuning=tuning),
                       (lambda t: None) if imu else None)
    assert vo.tuning is tuning and vo.tracker.tuning is tuning and vo.tracker.hard_px == 3.0  # at 240 px
    assert vo.th.init_px == (8.0 if imu else 12.0) * vo.cam.focal / tuning.reference_focal
    if not imu:
        assert vo.refinement.tuning is tuning
    vo.close()
