"""The bundle adjustments on constructed frames: noisy views of a known scene, perturbed poses, tracks that
jump; the refinement's windows as tracking freezes frames, and tracking's own local adjustment."""

import dataclasses

import numpy as np

from playful.geometry import matrix_to_rotvec
from playful.ingest.vo import VOTuning, refine
from playful.ingest.vo.bundle import rotvec_to_matrix
from playful.ingest.vo.frames import Frame
from playful.ingest.vo.solvers import project

FOCAL = 160.0


def scene(jumps: float, seed: int, n: int = 30, visible: int = 40, life: int = 10, edges: float = 0.0):
    """``n`` views 0.1 s apart from a camera walking 5 cm a frame and turning slowly; about
    ``visible`` points in view, each followed for ``life`` frames; KLT-like noise (0.3 px), and
    a share ``jumps`` of the observations 2-6 px off (a track that slid along an edge or
    switched to another corner). A share ``edges`` of the points lie on edges: their tracks follow
    the motion across the edge only, not along it (KLT's aperture problem), and the frames know
    each edge's normal."""
    rng = np.random.default_rng(seed)
    m = visible * (n // life + 1)
    X = rng.uniform([-2.0, -1.5, 3.0], [2.0, 1.5, 7.0], (m, 3))
    born = np.repeat(np.arange(0, n + life, life), visible)[:m] - rng.integers(0, life, m)
    C = np.stack([np.linspace(0, 0.05 * (n - 1), n), 0.05 * np.sin(np.linspace(0, 3, n)),
                  np.linspace(0, 0.3, n)], axis=1)
    R = rotvec_to_matrix(np.stack([np.zeros(n), np.linspace(0, 0.15, n), np.linspace(0, 0.05, n)], axis=1))
    edge_rng = np.random.default_rng(seed + 1000)  # rng's draws stay those of the scene without edges
    on_edge = edge_rng.random(m) < edges
    angle = edge_rng.uniform(0, np.pi, m)
    normal = np.stack([np.cos(angle), np.sin(angle)], 1) * on_edge[:, None]
    first = {}  # where each point was first seen
    frames = []
    for i in range(n):
        seen = np.flatnonzero((born <= i) & (i < born + life))
        true = project(R[i], C[i], X[seen])[0]
        start = np.array([first.setdefault(int(j), true[k]) for k, j in enumerate(seen)]).reshape(-1, 2)
        tangent = normal[seen] @ np.array([[0.0, -1.0], [1.0, 0.0]])
        xn = true - tangent * np.sum(tangent * (true - start), axis=1, keepdims=True)
        xn += rng.normal(0, 0.3 / FOCAL, (len(seen), 2))
        off = rng.random(len(seen)) < jumps
        d = rng.normal(0, 1, (off.sum(), 2))
        xn[off] += d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(2, 6, (off.sum(), 1)) / FOCAL
        frames.append(Frame(0.1 * i, seen.astype(np.int64), xn, None, valid=True, segment=0,
                            normals=normal[seen] if edges else None))
    return frames, R, C, X


def step_rotation_errors(frames, R) -> np.ndarray:
    """Degrees between the estimated and the true rotation of each step."""
    d = [(a.R.T @ b.R).T @ (Ra.T @ Rb) for a, b, Ra, Rb in zip(frames, frames[1:], R, R[1:])]
    return np.degrees(np.linalg.norm(matrix_to_rotvec(np.array(d)), axis=1))


def refined(jumps: float, seed: int, normals: bool = True, tuning: VOTuning = VOTuning(), **kinds):
    """(step rotation errors after refine_segments, before): poses perturbed by about 0.4 deg and
    2 cm (the first view, the map's gauge, stays), points by 5 cm; ``normals`` False: the frames do
    not know the edge normals."""
    frames, R, C, X = scene(jumps, seed, **kinds)
    if not normals:
        for f in frames:
            f.normals = None
    rng = np.random.default_rng(seed + 100)
    for i, f in enumerate(frames):
        f.R = R[i] @ (rotvec_to_matrix(rng.normal(0, 0.004, (1, 3)))[0] if i else np.eye(3))
        f.C = C[i] + (rng.normal(0, 0.02, 3) if i else 0)
    points = {(1, j): X[j] + rng.normal(0, 0.05, 3) for j in range(len(X))}
    before = step_rotation_errors(frames, R)
    refine.refine_segments(frames, points, {1: frames[0]}, FOCAL, min_points=12, tuning=tuning)
    return step_rotation_errors(frames, R), before


def test_bundle_adjustment_brings_the_step_rotations_back():
    after, before = refined(jumps=0.0, seed=0)
    assert np.median(before) > 0.4
    assert np.median(after) < 0.2 and after.max() < 0.4


def test_second_pass_without_the_observations_that_jumped(monkeypatch):
    """A fifth of the observations are 2-6 px off. Huber alone still lets them pull the poses;
    the second pass without those more than ``ba_gate_px`` off leaves the steps closer to the truth.
    Against the same two passes over every observation (so the gain is not just more iterations)."""
    gated = [refined(0.2, seed)[0] for seed in range(4)]
    adjust = refine.bundle_adjust

    def twice(*args, **kw):
        R, C, X, _ = adjust(*args, **kw)
        return adjust(R, C, X, *args[3:], **kw)

    monkeypatch.setattr(refine, "bundle_adjust", twice)
    both = [refined(0.2, seed, tuning=VOTuning(ba_gate_px=np.inf))[0] for seed in range(4)]
    assert all(g.max() < h.max() for g, h in zip(gated, both))
    assert np.mean([np.median(g) for g in gated]) < 0.85 * np.mean([np.median(h) for h in both])


def test_tracks_that_slide_along_their_edges_count_across_them_only():
    """Half the points lie on edges, and their tracks follow the motion across their edge only (KLT's
    aperture problem, as in a plain room). With the edges' normals the step rotations come out
    nearly as close as in the same scene of corners; taking the edge points as corners doubles the
    errors."""
    clean = [refined(0.0, seed)[0] for seed in range(3)]
    known = [refined(0.0, seed, edges=0.5)[0] for seed in range(3)]
    blind = [refined(0.0, seed, normals=False, edges=0.5)[0] for seed in range(3)]
    assert np.mean([np.median(k) for k in known]) < 1.5 * np.mean([np.median(c) for c in clean])
    assert all(np.median(b) > 1.5 * np.median(k) for k, b in zip(known, blind))
    assert np.mean([b.max() for b in blind]) > 1.4 * np.mean([k.max() for k in known])


def test_no_second_pass_when_every_observation_agrees(monkeypatch):
    calls = []
    adjust = refine.bundle_adjust

    def counted(*args, **kw):
        calls.append(len(args[5]))
        return adjust(*args, **kw)

    monkeypatch.setattr(refine, "bundle_adjust", counted)
    refined(0.2, seed=0, tuning=VOTuning(ba_gate_px=1e9))
    assert len(calls) == 1
    calls.clear()
    refined(0.2, seed=0)
    assert len(calls) == 2 and calls[1] < 0.9 * calls[0]  # the second pass sees fewer observations


def test_an_invalid_frame_and_the_gauge_stay_where_they_are():
    frames, R, C, X = scene(0.2, seed=5)
    for f, Ri, Ci in zip(frames, R, C):
        f.R, f.C = Ri.copy(), Ci.copy()
    frames[7].valid = False
    frames[7].R, frames[7].C = np.eye(3), np.full(3, 9.0)
    points = {(1, j): X[j].copy() for j in range(len(X))}
    refine.refine_segments(frames, points, {1: frames[0]}, FOCAL, min_points=12)
    np.testing.assert_array_equal(frames[7].C, np.full(3, 9.0))
    np.testing.assert_array_equal(frames[0].C, C[0])
    assert not np.array_equal(frames[8].C, C[8])  # the others moved (to fit the noise)


def perturbed(n: int, seed: int):
    """A ``scene`` of ``n`` views (a fifth of the observations off) with perturbed poses and points."""
    frames, R, C, X = scene(0.2, seed, n=n)
    rng = np.random.default_rng(seed + 100)
    for i, f in enumerate(frames):
        f.R = R[i] @ (rotvec_to_matrix(rng.normal(0, 0.004, (1, 3)))[0] if i else np.eye(3))
        f.C = C[i] + (rng.normal(0, 0.02, 3) if i else 0)
        f.index = i
    points = {(1, j): X[j] + rng.normal(0, 0.05, 3) for j in range(len(X))}
    return frames, points


def streamed(frames, points, threaded: bool, changed=None):
    """Frames frozen one at a time, as tracking freezes them; ``changed(refinement)`` after each."""
    refinement = refine.Refinement(frames, points, {1: frames[0]}, FOCAL, min_points=12, threaded=threaded)
    taken = []
    for i in range(1, len(frames) + 1):
        refinement.advance(i)
        taken.append(refinement.released)
        if changed is not None:
            changed(refinement)
    refinement.finish()
    return taken


def poses(frames):
    return np.array([f.R for f in frames]), np.array([f.C for f in frames])


def test_windows_taken_while_tracking_give_the_poses_of_the_finished_track():
    """150 views: windows 0-59, 45-104 and 90-149. Each taken as its last frame freezes and adjusted
    on the worker thread, they give the poses adjusting the finished track gives, to the bit (the
    landmarks do not change meanwhile), and the frames before the next window's first let their
    tracks go as soon as a window is taken."""
    frames, points = perturbed(150, seed=3)
    whole = [dataclasses.replace(f) for f in frames]
    refine.refine_segments(whole, dict(points), {1: whole[0]}, FOCAL, min_points=12)
    released = streamed(frames, points, threaded=True)
    R, C = poses(frames)
    np.testing.assert_array_equal(R, poses(whole)[0])
    np.testing.assert_array_equal(C, poses(whole)[1])
    assert max(released[:59]) == 0 and released[59] == 45  # frames 0-59 frozen: the first window
    assert max(released[:104]) == 45 and released[104] == 90 and released[-1] == 135


def test_a_landmark_triangulated_again_after_its_window_was_taken_does_not_change_it():
    """Once a window is taken, tracking may triangulate its landmarks again (a wider baseline): the
    window's poses are those of the landmarks it took, whatever the worker's timing."""
    frames, points = perturbed(150, seed=4)
    same = [dataclasses.replace(f) for f in frames]
    streamed(same, dict(points), threaded=False)

    def moved(refinement):
        if refinement.released >= 45 and not done:  # the first window is taken: half the landmarks move
            done.append(True)
            for k in list(points)[:len(points) // 2]:
                points[k] = points[k] + 0.5

    done = []

    streamed(frames, points, threaded=True, changed=moved)
    np.testing.assert_array_equal(poses(frames[:60])[1], poses(same[:60])[1])
    assert not np.array_equal(poses(frames[60:])[1], poses(same[60:])[1])  # the later windows took them


def test_window_membership_is_isin_on_sorted_ids():
    """observed_window's binary-search membership gives np.isin's mask, empty id lists included."""
    rng = np.random.default_rng(5)
    for _ in range(500):
        ids = rng.integers(0, 300, rng.integers(0, 40))
        known = np.unique(rng.integers(0, 300, rng.integers(0, 60)))
        np.testing.assert_array_equal(refine._member(ids, known), np.isin(ids, known))


def test_the_local_adjustment_brings_the_latest_poses_back_and_holds_the_oldest():
    """Tracking's local adjustment of a map's latest valid frames (at most ``local_ba_frames``, the first
    ``local_ba_held`` held): the free poses come back from an error, in place (an anchor holds its
    keyframe's pose arrays, and sees the adjusted pose), with the landmarks they see; the held frames,
    and the frames before the window, stay to the bit."""
    tuning = VOTuning()
    frames, R, C, X = scene(jumps=0.0, seed=3, n=30)
    rng = np.random.default_rng(7)
    for i, f in enumerate(frames):
        f.index = i
        if i >= 15:  # tracking went off after the held frames (10-14): about 0.4 deg and 2 cm
            f.R = R[i] @ rotvec_to_matrix(rng.normal(0, 0.004, (1, 3)))[0]
            f.C = C[i] + rng.normal(0, 0.02, 3)
        else:
            f.R, f.C = R[i].copy(), C[i].copy()
    landmarks = {j: X[j] + rng.normal(0, 0.03, 3) for j in range(len(X))}
    before = [(f.R.copy(), f.C.copy()) for f in frames]
    arrays = [(f.R, f.C) for f in frames]
    adjusted = refine.adjust_latest(frames, landmarks, 1, FOCAL, 12, tuning)
    window = frames[-tuning.local_ba_frames:]
    held = tuning.local_ba_held
    assert adjusted is not None and window[0].index == 10
    for f, (R0, C0), (R_, C_) in zip(frames, before, arrays):
        assert f.R is R_ and f.C is C_  # in place
        if f.index < window[held].index:  # before the window, or held
            np.testing.assert_array_equal(f.R, R0)
            np.testing.assert_array_equal(f.C, C0)
    free = window[held - 1:]
    errors = step_rotation_errors(free, R[free[0].index:])
    drifted = step_rotation_errors([dataclasses.replace(f, R=R0) for f, (R0, _) in zip(frames, before)][free[0].index:],
                                   R[free[0].index:])
    assert np.median(errors) < 0.4 * np.median(drifted) and errors.max() < 0.5 * drifted.max()
    moved = {t for t, x in adjusted if not np.array_equal(x, landmarks[t])}
    assert len(moved) > 60  # the points the window sees three times


def test_too_short_a_run_is_not_adjusted():
    frames, R, C, X = scene(jumps=0.0, seed=3, n=7)
    for i, f in enumerate(frames):
        f.R, f.C = R[i].copy(), C[i].copy()
    assert refine.adjust_latest(frames, {j: X[j] for j in range(len(X))}, 1, FOCAL, 12) is None
