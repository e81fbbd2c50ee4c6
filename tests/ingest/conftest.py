"""Recordings the VO tests here and in vo/ share (made once per session: synthesising them is most of their cost)."""

from __future__ import annotations

import av
import numpy as np
import pytest

from playful.ingest.calibration import load_calibration
from playful.ingest.frame_telemetry import recording_telemetry
from playful.ingest.imu_rotation import imu_rotation_source
from tests.ingest.helpers import play_video


@pytest.fixture(scope="session")
def walk(tmp_path_factory):
    """One 6 s play recording (seed 4: walks, turns and pauses), 320x240 at 10 fps."""
    return play_video(tmp_path_factory.mktemp("vo_walk"), seconds=6, seed=4, env="office")


@pytest.fixture(scope="session")
def long_walk(tmp_path_factory):
    """(camera, grey frames with times, IMU rotation) of a 20 s play recording (320x240, 10 fps: 200
    frames; windows of the refinement at 0, 45, 90 and 135) with a white wall for 1 s (frames 90-99:
    failures and a new segment) and a camera that stands still for 4 s (frame 150 again until 189:
    no keyframe meanwhile, the last one falls far behind)."""
    video = play_video(tmp_path_factory.mktemp("vo_long"), seconds=20, seed=4, env="office")
    with av.open(str(video)) as container:
        frames = [(f.to_ndarray(format="gray"), float(f.time)) for f in container.decode(video=0)]
    for i in range(90, 100):
        frames[i] = (np.full_like(frames[i][0], 250), frames[i][1])
    for i in range(151, 190):
        frames[i] = (frames[150][0], frames[i][1])
    cam = load_calibration(video.with_suffix(".intrinsics.json"))
    return cam, frames, imu_rotation_source(recording_telemetry([video], [0.0]))
