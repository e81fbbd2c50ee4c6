"""How far a track is frozen (frozen_before): never past what the odometry still reads, never back."""

from __future__ import annotations

import numpy as np

from playful.ingest.vo import VOTuning
from playful.ingest.vo.frames import Frame, frozen_before


def frames(n: int, valid: bool = True, start: int = 0) -> list[Frame]:
    return [Frame(0.1 * i, np.zeros(0, np.int64), np.zeros((0, 2)), None, valid=valid, index=i)
            for i in range(start, start + n)]


def test_the_last_keyframe_and_a_first_view_are_never_frozen():
    """The odometry reads their poses for as long as they stay what they are, however far behind: the
    frozen frames end ``relocalise_frames`` before the earliest of them and of the latest valid frame."""
    margin = VOTuning().relocalise_frames
    track = frames(200)
    assert frozen_before(track, 0, (None, None), margin) == 199 - margin - 1
    keyframe, first = track[120], track[100]
    assert frozen_before(track, 0, (None, keyframe), margin) == 120 - margin - 1
    assert frozen_before(track, 0, (first, keyframe), margin) == 100 - margin - 1
    for f in track[150:]:
        f.valid = False  # a failure: the latest valid frame (149) is where a new map may start
    assert frozen_before(track, 0, (None, None), margin) == 149 - margin - 1
    assert frozen_before(track, 140, (None, None), margin) == 140  # it never goes back
    track += frames(200, valid=False, start=200)  # a long failure: nothing more freezes (each call stays short)
    assert frozen_before(track, 140, (None, None), margin) == 140
