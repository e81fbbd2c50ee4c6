"""bundle_adjust on constructed problems: noise-free views of a random scene, a track that jumps, a
long window of short tracks (the banded Schur product); its block sums against a plain loop; the
compiled kernels against the numpy path, and the numpy path where numba cannot be imported."""

import logging
import sys

import numpy as np
import pytest

from playful.ingest.vo import bundle
from playful.ingest.vo.bundle import _bands, _GroupSums, _RunSums, bundle_adjust, rotvec_to_matrix
from playful.ingest.vo.solvers import project


def angle_deg(R):
    return np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)))


@pytest.mark.parametrize("compiled", [True, False])
def test_bundle_adjustment_recovers_perturbed_poses_and_points(compiled):
    """Noise-free views of a random scene: perturbed poses and points return to the truth (two poses
    fixed: the gauge, scale included); a track that jumps about (8 px) is left with its error. In
    numba's kernels and in numpy."""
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
    Rb, Cb, Xb, err = bundle_adjust(R0, C0, X0, cam, pt, obs, free, f=160.0, iterations=10, compiled=compiled)
    assert np.abs(Cb - C).max() < 2e-3 and angle_deg(np.einsum("nji,njk->nik", Rb, R)).max() < 0.05
    assert np.abs(Xb - X)[~np.isin(np.arange(m), 5)].max() < 0.02
    assert np.median(err[~bad]) < 0.05 and np.median(err[bad]) > 3.0
    # the fixed poses stay to the bit; the inputs are not written to
    assert np.array_equal(Rb[~free], R[~free]) and np.array_equal(Cb[~free], C[~free])
    assert not np.array_equal(R0[free], Rb[free])
    # the coupling matrix takes one observation per camera and point: a repeated one is refused
    twice = np.r_[np.arange(len(obs)), 0]
    with pytest.raises(ValueError, match="more than once"):
        bundle_adjust(R0, C0, X0, cam[twice], pt[twice], obs[twice], free, f=160.0, compiled=compiled)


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
    """The per-point sums are those of a plain loop to the bit (a group's rows in the order they come),
    empty groups included; the per-pose sums of rows that come in runs (a window's observations
    are in camera order) equal them but for rounding."""
    rng = np.random.default_rng(2)
    group = rng.integers(0, 40, 3000)
    group[group == 13] = 12  # group 13 gets nothing, nor does 40
    rows = rng.normal(size=(3000, 6, 6)) * 10.0 ** rng.integers(-6, 6, (3000, 1, 1))
    loop = _loop(group, rows, 41)
    sums = _GroupSums(group, 41)
    assert np.array_equal(sums(rows), loop) and not loop[13].any() and not loop[40].any()
    assert np.array_equal(sums(rows[:, 0, :3]), _loop(group, rows[:, 0, :3], 41))  # another width
    order = np.argsort(group, kind="stable")
    runs = _RunSums(group[order], 41)(rows[order])
    assert np.allclose(runs, loop, rtol=1e-12, atol=1e-9) and not runs[13].any() and not runs[40].any()
    assert np.allclose(_RunSums(group[order], 41)(rows[order][:, :, 3:]), loop[:, :, 3:], rtol=1e-12, atol=1e-9)


def _short_tracks(rng, n=40, m=300, life=(4, 14), far=20):
    """A sideways walk of n poses past m points, each seen by a run of ``life`` poses, and ``far``
    distant points seen by all: the shape of the refinement's 60-pose windows."""
    C = np.stack([np.linspace(0, 4.0, n), 0.05 * np.sin(np.arange(n)), np.zeros(n)], axis=1)
    R = rotvec_to_matrix(np.stack([np.zeros(n), 0.02 * np.cos(np.arange(n) / 3), np.zeros(n)], axis=1))
    start = rng.integers(-5, n, m)
    length = rng.integers(*life, m)
    X = np.concatenate([np.stack([C[np.clip(start + length // 2, 0, n - 1), 0] + rng.uniform(-1, 1, m),
                                  rng.uniform(-1, 1, m), rng.uniform(3, 6, m)], axis=1),
                        np.stack([rng.uniform(-20, 24, far), rng.uniform(-5, 5, far), np.full(far, 60.0)], axis=1)])
    first = np.r_[np.clip(start, 0, n - 1), np.zeros(far, int)]
    last = np.r_[np.clip(start + length, 0, n - 1), np.full(far, n - 1)]
    cam, pt = (a.ravel() for a in np.meshgrid(np.arange(n), np.arange(len(X)), indexing="ij"))
    seen = (cam >= first[pt]) & (cam <= last[pt])
    cam, pt = cam[seen], pt[seen]
    obs = np.stack([project(R[c], C[c], X[p:p + 1])[0][0] for c, p in zip(cam, pt)])
    return R, C, X, cam, pt, obs


def test_the_banded_schur_product_takes_every_pose_pair_that_shares_a_point(monkeypatch):
    """Every pair of poses that sees a point lies in a band with that point's column (so the banded
    product is the dense one); on short tracks the bands cover well under the dense product; and
    the adjustment banded equals it dense but for rounding, in camera order or any other."""
    rng = np.random.default_rng(3)
    R, C, X, cam, pt, obs = _short_tracks(rng)
    n, m = len(R), len(X)
    col, order, bands = _bands(cam, pt, n, m)
    assert np.array_equal(np.sort(order), np.arange(m)) and np.array_equal(col[order], np.arange(m))
    for p in range(m):
        seers = cam[pt == p]
        lo, hi = 6 * seers.min(), 6 * seers.max() + 6
        assert any(r0 <= lo and hi <= r1 and q0 <= 3 * col[p] < q1 for r0, r1, q0, q1 in bands), p
    flops = sum((r1 - r0) ** 2 * (q1 - q0) for r0, r1, q0, q1 in bands)
    assert flops < 0.5 * (6 * n) ** 2 * (3 * m)

    free = np.r_[False, False, np.ones(n - 2, bool)]
    R0 = R @ rotvec_to_matrix(rng.normal(0, 0.003, (n, 3)))
    C0 = C + rng.normal(0, 0.01, (n, 3))
    R0[~free], C0[~free] = R[~free], C[~free]
    X0 = X + rng.normal(0, 0.02, X.shape)
    problem = (R0, C0, X0, cam, pt, obs, free)
    banded = bundle_adjust(*problem, f=160.0)
    monkeypatch.setattr(bundle, "BAND_MIN_POSES", 10 ** 6)
    dense = bundle_adjust(*problem, f=160.0)
    shuffle = rng.permutation(len(cam))  # pose sums by bins, not runs
    shuffled = bundle_adjust(R0, C0, X0, cam[shuffle], pt[shuffle], obs[shuffle], free, f=160.0)
    for a, b in zip(banded[:3], dense[:3]):
        assert np.allclose(a, b, rtol=0, atol=1e-9)
    for a, b in zip(banded[:3], shuffled[:3]):
        assert np.allclose(a, b, rtol=0, atol=1e-9)
    assert np.allclose(banded[3][shuffle], shuffled[3], atol=1e-9)
    assert np.abs(banded[1] - C).max() < 2e-3 and np.median(banded[3]) < 0.05


def _loop(group, rows, size):
    out = np.zeros((size,) + rows.shape[1:])
    for g, row in zip(group, rows):
        out[g] += row
    return out


def _edge_problem(rng, banded: bool):
    """Noisy views with outliers (Huber's linear part), half the observations on edges, two held
    poses, in camera order; ``banded``: a long window of short tracks (the banded Schur product)."""
    if banded:
        R, C, X, cam, pt, obs = _short_tracks(rng)
    else:
        n, m = 12, 80
        X = rng.uniform([-2, -1, 3], [2, 1, 6], (m, 3))
        C = np.stack([np.linspace(0, 0.6, n), 0.02 * np.sin(np.arange(n)), np.zeros(n)], axis=1)
        R = rotvec_to_matrix(np.stack([np.zeros(n), np.linspace(0, 0.1, n), np.zeros(n)], axis=1))
        cam, pt = (a.ravel() for a in np.meshgrid(np.arange(n), np.arange(m), indexing="ij"))
        keep = rng.random(len(cam)) < 0.8
        cam, pt = cam[keep], pt[keep]
        obs = np.stack([project(R[c], C[c], X[p:p + 1])[0][0] for c, p in zip(cam, pt)])
    n = len(R)
    obs = obs + rng.normal(0, 0.3 / 160, obs.shape)
    obs[rng.random(len(obs)) < 0.05] += rng.normal(0, 5 / 160, 2)
    angle = rng.uniform(0, np.pi, len(obs))
    normals = np.stack([np.cos(angle), np.sin(angle)], axis=1) * (rng.random(len(obs)) < 0.5)[:, None]
    free = np.r_[False, False, np.ones(n - 2, bool)]
    R0 = R @ rotvec_to_matrix(rng.normal(0, 0.003, (n, 3)))
    C0 = C + rng.normal(0, 0.01, (n, 3))
    R0[~free], C0[~free] = R[~free], C[~free]
    return (R0, C0, X + rng.normal(0, 0.02, X.shape), cam, pt, obs, free), normals


@pytest.mark.slow
@pytest.mark.parametrize("banded", [False, True])
def test_the_compiled_kernels_adjust_as_the_numpy_path_does(banded):
    """numba's kernels do the numpy path's work per observation: on noisy problems with outliers and
    edge observations, held poses, in camera order and shuffled, both give the same poses, points
    and errors but for rounding; and the inputs are left as they were."""
    rng = np.random.default_rng(4)
    problem, normals = _edge_problem(rng, banded)
    copies = [a.copy() for a in problem]
    kw = dict(f=160.0, huber_px=0.5, normals=normals, along=0.1)
    compiled = bundle_adjust(*problem, **kw, compiled=True)
    numpy = bundle_adjust(*problem, **kw, compiled=False)
    assert all(np.array_equal(a, b) for a, b in zip(problem, copies))
    moved = np.abs(numpy[1] - problem[1]).max()
    assert moved > 1e-3  # it adjusted something
    for a, b in zip(compiled, numpy):
        assert np.allclose(a, b, rtol=0, atol=1e-9)
    R0, C0, X0, cam, pt, obs, free = problem
    shuffle = rng.permutation(len(cam))
    shuffled = bundle_adjust(R0, C0, X0, cam[shuffle], pt[shuffle], obs[shuffle], free,
                             **{**kw, "normals": normals[shuffle]}, compiled=True)
    for a, b in zip(shuffled[:3], numpy[:3]):
        assert np.allclose(a, b, rtol=0, atol=1e-9)
    assert np.allclose(shuffled[3], numpy[3][shuffle], atol=1e-9)
    # without edge normals, and with no iteration at all: the errors where it starts
    plain = [bundle_adjust(*problem, f=160.0, iterations=0, compiled=c)[3] for c in (True, False)]
    assert np.allclose(*plain, rtol=1e-12, atol=1e-12) and np.median(plain[0]) > 1.0


@pytest.mark.parametrize("failure", ["no numba", "no cache"])
def test_without_numba_the_numpy_path_adjusts_and_says_so_once(monkeypatch, caplog, failure):
    """Where numba cannot be imported (not installed, or one that refuses this numpy) or cannot
    compile and cache the kernels (a read-only install and home), the adjustment runs in numpy with
    a warning, once, and so does a VO's centre solver; asking for the kernels then raises."""
    from playful.ingest.calibration import approximate_camera
    from playful.ingest.vo import VisualOnlyOdometry, compiled, kernels

    rng = np.random.default_rng(5)
    problem, normals = _edge_problem(rng, banded=False)
    monkeypatch.setattr(compiled, "_MODULE", compiled._UNSET)
    if failure == "no numba":
        monkeypatch.setitem(sys.modules, "playful.ingest.vo.kernels", None)  # its import fails
        expected = "numba's kernels cannot be used (ModuleNotFoundError: import of playful.ingest.vo.kernels"
    else:
        def check():
            raise RuntimeError("cannot cache function 'cost': no locator available")

        monkeypatch.setattr(kernels, "check", check)
        expected = "numba's kernels cannot be used (RuntimeError: cannot cache function 'cost'"
    with caplog.at_level(logging.WARNING, logger="playful.ingest.vo"):
        first = bundle_adjust(*problem, f=160.0, normals=normals)
        second = bundle_adjust(*problem, f=160.0, normals=normals)
        vo = VisualOnlyOdometry(approximate_camera(320, 240))
        vo.close()
    assert len(caplog.records) == 1 and caplog.records[0].getMessage().startswith(expected)
    assert vo.compiled_solvers is False
    numpy = bundle_adjust(*problem, f=160.0, normals=normals, compiled=False)
    for out in (first, second):
        assert all(np.array_equal(a, b) for a, b in zip(out, numpy))
    with pytest.raises((ImportError, RuntimeError)):
        bundle_adjust(*problem, f=160.0, compiled=True)
