"""The life cycle both strategies share, over whole recordings: what freezes stays frozen, tracks are let
go, failures start new segments, and the frames waiting for a map end as they should."""

from __future__ import annotations

import numpy as np
import pytest

from playful.geometry import rotvec_to_matrix
from playful.ingest.actions import compute_actions
from playful.ingest.calibration import load_calibration
from playful.ingest.vo import VOOptions, VOTuning, make_odometry
from playful.ingest.vo.frames import Observation, State
from tests.ingest.vo.helpers import run, scene_vo, see, textured

# the refinement takes no window while a segment is open: only tracking changes the open segment's poses
NO_WINDOWS = VOTuning(ba_window=10 ** 6)


def frozen_states(long_walk, imu: bool, scramble: bool) -> tuple[dict, object]:
    """Each frame's (R, C, valid, segment, exact) when it froze; ``scramble``: its pose then made absurd.

    Without IMU the refinement adjusts a segment's frozen poses once a frame of a later segment
    freezes (and takes no window of an open segment here): ``exact`` where the frame's segment was
    still open when it froze. Checks, after every frame, that nothing changed a frozen pose of an
    open segment."""
    seen: dict[int, tuple] = {}

    def record(vo):
        top = next((g.segment for g in reversed(vo.frames[:vo.frozen]) if g.valid), -1)  # the open segment
        for f in vo.frames[len(seen):vo.frozen]:
            seen[f.index] = (None if f.R is None else f.R.copy(), None if f.C is None else f.C.copy(),
                             f.valid, f.segment, imu or f.segment == top)
            if scramble and f.R is not None:
                f.R, f.C = f.R[::-1].copy(), f.C + 1000.0
        for i, (R, C, _, segment, exact) in seen.items():
            if exact and R is not None and (imu or segment == top):
                f = vo.frames[i]
                np.testing.assert_array_equal(f.R, R[::-1] if scramble else R, err_msg=str(i))
                np.testing.assert_array_equal(f.C, C + 1000.0 if scramble else C, err_msg=str(i))

    vo = run(long_walk, imu, record, tuning=NO_WINDOWS, threaded=False)
    vo.close()
    return seen, vo


@pytest.mark.slow
@pytest.mark.parametrize("imu", [True, False])
def test_frozen_frames_are_never_changed_nor_read_again(long_walk, imu):
    """What the refinement's thread and the release of tracks rely on: once a frame is frozen,
    tracking neither changes its pose, validity or segment again, nor reads its pose: poses made
    absurd as they freeze stay so, and every later frame gets the pose it gets without that.
    Failures, new segments and a long still stretch included. (Without IMU the refinement, which
    does change frozen poses, is left out: see ``frozen_states``.)"""
    plain, _ = frozen_states(long_walk, imu, scramble=False)
    scrambled, vo = frozen_states(long_walk, imu, scramble=True)
    assert len(plain) > 150 and len({f.segment for f in vo.frames}) >= 2  # frozen as it went; a failure
    assert plain.keys() == scrambled.keys()
    exact = 0
    for i, (R, C, valid, segment, open_) in plain.items():
        f, (R2, C2, _, _, _) = vo.frames[i], scrambled[i]
        assert (f.valid, f.segment) == (valid, segment) == scrambled[i][2:4], i
        if R is None:
            assert R2 is None and f.R is None, i
        elif open_:  # its pose when it froze: as without scrambling
            np.testing.assert_array_equal(R2, R, err_msg=str(i))
            np.testing.assert_array_equal(C2, C, err_msg=str(i))
            exact += 1
    assert exact > 120  # posed frames compared


@pytest.mark.slow
@pytest.mark.parametrize("imu", [True, False])
def test_tracks_are_let_go_as_the_recording_goes(long_walk, imu):
    """Memory stays bounded: frames behind the tracking (and, without IMU, behind the refinement's next
    window) drop their tracks; the poses are still there."""
    held = []
    vo = run(long_walk, imu, lambda vo: held.append(sum(f.ids is not None for f in vo.frames)))
    track = vo.finish()
    tuning = VOTuning()
    limit = tuning.relocalise_frames + 20 + (0 if imu else tuning.ba_window)
    assert max(held) <= limit and held[-1] < 0.5 * len(vo.frames), (max(held), limit)
    assert track.valid[:85].mean() > 0.9 and track.valid[110:].mean() > 0.9


@pytest.mark.parametrize("imu", [True, False])
def test_blank_frames_are_invalid_and_vo_recovers(walk, imu):
    """A white wall in the middle of a recording: those frames invalid, never an exception, then valid
    again, in a new segment that no action spans."""
    cam = load_calibration(walk.with_suffix(".intrinsics.json"))
    vo = make_odometry(cam, VOOptions(), (lambda t: np.eye(3)) if imu else None)  # a camera that only slides
    big = textured(np.random.default_rng(0))
    t = 0.0
    for i in range(40):
        if 15 <= i < 25:
            frame = np.full((240, 320), 250, np.uint8)
        else:
            frame = np.ascontiguousarray(big[60:300, 40 + 3 * i:360 + 3 * i])  # slides sideways
        vo.add(frame, t)
        t += 0.1
    track = vo.finish()
    assert track.imu is imu and len(vo.failures) >= 10 and vo.state is State.TRACKING
    assert not track.valid[15:25].any()
    assert track.valid[:15].mean() > 0.8 and track.valid[26:].mean() > 0.8
    assert track.segment[30] != track.segment[5]  # after the failure, a new segment
    T, valid, quality, segment = track.at(track.times)
    seen = np.unique(track.segment[valid])  # numbered 0, 1, ... among these frames
    np.testing.assert_array_equal(segment, np.where(valid, np.searchsorted(seen, track.segment), -1))
    assert segment.max() == len(seen) - 1 >= 1
    actions = compute_actions(T, valid, segment=segment)
    assert not np.any(actions.valid[:-1] & (segment[:-1] != segment[1:]))  # no action spans a failure
    assert np.all(np.isnan(quality[~valid])) and np.all(quality[valid] >= 0)
    # kept frames either side of the failure (the failed ones were not kept): both keep their poses
    kept = track.times[track.valid]
    T, valid, quality, segment = track.at(kept)
    assert valid.all() and segment.max() >= 1
    actions = compute_actions(T, valid, segment=segment)
    across = np.flatnonzero(segment[1:] != segment[:-1])
    assert len(across) and not actions.valid[across].any() and actions.valid[across + 1].all()


def test_a_failure_leaves_the_waiting_frames_of_an_initialisation_as_a_timeout_would():
    """A first view, then frames that wait for a map: one a rotation explains exactly (placed: a zero
    step), one a rotation explains to within the parallax a map needs (its rotation kept), one nothing
    explains; then the tracks are lost (a white wall). The placed frame keeps its zero step, the
    explained one becomes one, the others stay invalid."""
    rng = np.random.default_rng(0)
    Z = 1 / rng.uniform(1 / 12, 1 / 1.5, 60)  # uniform in inverse depth: their parallax differs
    X = np.column_stack([rng.uniform(-0.6, 0.6, 60) * Z, rng.uniform(-0.4, 0.4, 60) * Z, Z])
    ids = np.arange(60)
    vo = scene_vo(imu=False)
    see(vo, 0.0, np.zeros(3), ids, X, False)
    see(vo, 0.1, np.zeros(3), ids, X, False, rotvec_to_matrix(np.radians([0.0, 1.0, 0.0])))  # turned
    see(vo, 0.2, np.array([0.2, 0.0, 0.0]), ids, X, False)  # 20 cm sideways: some parallax
    jitter = rng.normal(0, 1, (16, 2))  # points moved at random, 8 px: no rotation explains that
    xn = X[:16, :2] / X[:16, 2:] + jitter / np.linalg.norm(jitter, axis=1, keepdims=True) * 8 / 160
    vo.add_observation(Observation(0.3, ids[:16], xn, None, None))
    first, placed, explained, unexplained = vo.frames
    assert vo.state is State.INITIALISING and vo.initialisation.waiting == [placed, explained, unexplained]
    assert placed.valid and not explained.valid and explained.R_rel is not None and unexplained.R_rel is None
    vo.add_observation(Observation(0.4, np.zeros(0, np.int64), np.zeros((0, 2)), None, None))  # a white wall
    wall = vo.frames[-1]
    assert vo.failures == [(0.4, "0 tracks")] and vo.segment == 1 and vo.state is State.LOST
    assert placed.valid and np.array_equal(placed.C, first.C)
    assert explained.valid and np.array_equal(explained.C, first.C)
    np.testing.assert_allclose(explained.R, first.R @ explained.R_rel.T)
    assert not unexplained.valid and not wall.valid
    vo.close()
