"""bundle_adjust on constructed problems: noise-free views of a random scene, a track that jumps;
its block sums against a plain loop."""

import numpy as np
import pytest

from playful.ingest.vo.bundle import _GroupSums, bundle_adjust, rotvec_to_matrix
from playful.ingest.vo.solvers import project


def angle_deg(R):
    return np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)))


def test_bundle_adjustment_recovers_perturbed_poses_and_points():
    """Noise-free views of a random scene: perturbed poses and points return to the truth (two poses
    fixed: the gauge, scale included); a track that jumps about (8 px) is left with its error."""
    rng = np.random.default_rng(0)
    n, m = 8, 60
    X = rng.uniform([-2, -1, 3], [2, 1, 6], (m, 3))
    C = np.stack([np.linspace(0, 0.7, n), np.zeros(n), np.linspace(0, 0.3, n)], axis=1)
    R = rotvec_to_matrix(np.stack([np.zeros(n), np.linspace(0, 0.2, n), np.zeros(n)], axis=1))
    cam, pt = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    cam, pt = cam.ravel(), pt.ravel()
    obs = np.concatenate([project(R[i], C[i], X)[0] for i in range(n)])
    bad = pt == 5
    obs[bad] += rng.choice([-0.05, 0.05], (n, 2))
    free = np.ones(n, bool)
    free[:2] = False
    R0 = R @ rotvec_to_matrix(rng.normal(0, 0.01, (n, 3)))
    C0 = C + rng.normal(0, 0.02, (n, 3))
    R0[~free], C0[~free] = R[~free], C[~free]
    X0 = X + rng.normal(0, 0.05, (m, 3))
    Rb, Cb, Xb, err = bundle_adjust(R0, C0, X0, cam, pt, obs, free, f=160.0, iterations=10)
    assert np.abs(Cb - C).max() < 2e-3 and angle_deg(np.einsum("nji,njk->nik", Rb, R)).max() < 0.05
    assert np.abs(Xb - X)[~np.isin(np.arange(m), 5)].max() < 0.02
    assert np.median(err[~bad]) < 0.05 and np.median(err[bad]) > 3.0
    # the fixed poses stay to the bit; the inputs are not written to
    assert np.array_equal(Rb[~free], R[~free]) and np.array_equal(Cb[~free], C[~free])
    assert not np.array_equal(R0[free], Rb[free])
    # the coupling matrix takes one observation per camera and point: a repeated one is refused
    twice = np.r_[np.arange(len(obs)), 0]
    with pytest.raises(ValueError, match="more than once"):
        bundle_adjust(R0, C0, X0, cam[twice], pt[twice], obs[twice], free, f=160.0)


def test_a_point_left_without_observations_keeps_its_place():
    """A second pass drops observations: a point left with none keeps its place (its block sums are
    empty) while the poses and the other points are adjusted."""
    rng = np.random.default_rng(1)
    n, m = 5, 30
    X = rng.uniform([-2, -1, 3], [2, 1, 6], (m, 3))
    C = np.stack([np.linspace(0, 0.4, n), np.zeros(n), np.zeros(n)], axis=1)
    R = np.repeat(np.eye(3)[None], n, axis=0)
    cam, pt = (a.ravel() for a in np.meshgrid(np.arange(n), np.arange(m), indexing="ij"))
    seen = pt != 7
    obs = np.concatenate([project(R[i], C[i], X)[0] for i in range(n)])
    free = np.r_[False, np.ones(n - 1, bool)]
    X0 = X + rng.normal(0, 0.02, (m, 3))
    C0 = C.copy()
    C0[1:] += 0.01
    problem = (R, C0, X0, cam[seen], pt[seen], obs[seen], free)
    *_, before = bundle_adjust(*problem, f=160.0, iterations=0)
    _, Cb, Xb, err = bundle_adjust(*problem, f=160.0)
    assert np.array_equal(Xb[7], X0[7]) and np.isfinite(Xb).all() and len(err) == seen.sum()
    assert np.median(before) > 0.5 and np.median(err) < 0.1 * np.median(before)


def test_block_sums_add_in_observation_order_as_a_loop_does():
    """The per-point and per-pose sums are those of a plain loop to the bit (a group's rows in the
    order they come, as the sparse product before them summed), empty groups included."""
    rng = np.random.default_rng(2)
    group = rng.integers(0, 40, 3000)
    group[group == 13] = 12  # group 13 gets nothing, nor does 40
    rows = rng.normal(size=(3000, 6, 6)) * 10.0 ** rng.integers(-6, 6, (3000, 1, 1))
    loop = _loop(group, rows, 41)
    sums = _GroupSums(group, 41)
    assert np.array_equal(sums(rows), loop) and not loop[13].any() and not loop[40].any()
    assert np.array_equal(sums(rows[:, 0, :3]), _loop(group, rows[:, 0, :3], 41))  # another width
    # the order matters to the bit: np.add.reduceat over the grouped rows sums otherwise
    order = np.argsort(group, kind="stable")
    starts = np.r_[0, np.flatnonzero(np.diff(group[order])) + 1]
    assert not np.array_equal(np.add.reduceat(rows[order], starts), loop[np.unique(group)])


def _loop(group, rows, size):
    out = np.zeros((size,) + rows.shape[1:])
    for g, row in zip(group, rows):
        out[g] += row
    return out
