"""The VO's geometric solvers (playful.ingest.vo.solvers) against exact synthetic geometry."""

from __future__ import annotations

import numpy as np
import pytest

from playful.geometry import matrix_to_rotvec, rotvec_to_matrix
from playful.ingest.vo.solvers import (_draws, _pairs, centre_known_rotation, draw_order, in_order, pnp,
                                      translation_known_rotation)

PX = 1.0 / 160.0  # one pixel in normalised units at a 160 px focal length


def landmarks_seen_from(R_wc, C, n, rng, noise_px=0.3):
    X = C + rng.uniform([-2, -1.5, 1.5], [2, 1.5, 6], (n, 3)) @ R_wc.T  # in front of the camera
    Y = (X - C) @ R_wc
    x = Y[:, :2] / Y[:, 2:3] + rng.normal(0, noise_px * PX, (n, 2))
    return X, x


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("seed,draws", [(0, 0), (1, 0), (2, 0), (0, 1), (1, 7)])
def test_centre_with_known_rotation_despite_outliers(seed, draws, compiled):
    rng = np.random.default_rng(seed)
    R = rotvec_to_matrix(rng.normal(0, 0.3, 3))
    C = rng.normal(0, 1, 3)
    X, clean = landmarks_seen_from(R, C, 120, rng)
    x = clean.copy()
    bad = rng.choice(120, 40, replace=False)
    x[bad] += rng.uniform(-0.3, 0.3, (40, 2))  # a third of the tracks drifted (tens of pixels)
    outliers = np.linalg.norm(x - clean, axis=1) > 3 * PX
    c, inliers = centre_known_rotation(R, X, x, 1.5 * PX, seed=draws, compiled=compiled)
    assert np.linalg.norm(c - C) < 0.01
    assert not (inliers & outliers).any()
    assert inliers.sum() >= 0.9 * (120 - outliers.sum())


@pytest.mark.parametrize("compiled", [False, True])
def test_centre_needs_three_consistent_points(compiled):
    rng = np.random.default_rng(3)
    X, x = landmarks_seen_from(np.eye(3), np.zeros(3), 20, rng)
    x += rng.uniform(-0.5, 0.5, x.shape)  # nothing agrees
    c, inliers = centre_known_rotation(np.eye(3), X, x, 1.5 * PX, compiled=compiled)
    assert c is None and inliers.sum() < 3


def test_the_compiled_centre_is_the_numpy_one():
    """numba's kernel draws the same hypotheses, takes the same best one and reweights as numpy does:
    on problems with outliers, points behind the camera, few points and none that agree, the same
    inliers and the same centre but for rounding (or both none)."""
    rng = np.random.default_rng(8)
    agreed = 0
    for trial in range(60):
        n = int(rng.integers(2, 150))
        R, C = rotvec_to_matrix(rng.normal(0, 0.3, 3)), rng.normal(0, 1, 3)
        X, x = landmarks_seen_from(R, C, n, rng, noise_px=rng.uniform(0.1, 1.0))
        bad = rng.random(n) < rng.uniform(0, 0.9)
        x[bad] += rng.uniform(-0.3, 0.3, (bad.sum(), 2))
        behind = rng.random(n) < 0.05
        X[behind] = C - (X[behind] - C)  # a few landmarks behind the camera
        numpy = centre_known_rotation(R, X, x, 1.5 * PX, seed=trial % 3)
        compiled = centre_known_rotation(R, X, x, 1.5 * PX, seed=trial % 3, compiled=True)
        assert np.array_equal(numpy[1], compiled[1]), trial
        assert (numpy[0] is None) == (compiled[0] is None), trial
        if numpy[0] is not None:
            np.testing.assert_allclose(compiled[0], numpy[0], rtol=0, atol=1e-9, err_msg=str(trial))
            agreed += 1
    assert 20 < agreed < 60  # both outcomes were tried


@pytest.mark.parametrize("draws", [0, 3])
def test_translation_direction_with_known_rotation(draws):
    """t . (R x1 x x2) = 0: the direction (not the length) of the second camera's translation, with sign."""
    rng = np.random.default_rng(4)
    R21 = rotvec_to_matrix(np.array([0.02, -0.1, 0.01]))
    t21 = np.array([0.3, -0.05, 0.1])
    X1 = rng.uniform([-2, -1.5, 2], [2, 1.5, 6], (150, 3))  # camera 1 at the origin
    X2 = X1 @ R21.T + t21
    x1 = X1[:, :2] / X1[:, 2:3] + rng.normal(0, 0.1 * PX, (150, 2))
    x2 = X2[:, :2] / X2[:, 2:3] + rng.normal(0, 0.1 * PX, (150, 2))
    x2[:30] += rng.uniform(-0.2, 0.2, (30, 2))
    t, inliers = translation_known_rotation(x1, x2, R21, 1.5 * PX, seed=draws)
    angle = np.degrees(np.arccos(np.clip(t @ t21 / np.linalg.norm(t21), -1, 1)))
    assert angle < 1.0 and abs(np.linalg.norm(t) - 1) < 1e-9
    assert inliers[30:].mean() > 0.9


def test_draw_order_keeps_seed_zero_and_puts_masks_back():
    assert draw_order(50, 0) is None
    order = draw_order(50, 3)
    assert sorted(order) == list(range(50)) and not np.array_equal(order, np.arange(50))
    np.testing.assert_array_equal(order, draw_order(50, 3))  # a seed is one order
    assert not np.array_equal(order, draw_order(50, 4))
    mask = np.arange(50) % 3 == 0
    np.testing.assert_array_equal(in_order(mask[order], order), mask)  # what OpenCV saw, put back
    np.testing.assert_array_equal(in_order(mask, None), mask)


def test_kept_draws_are_a_new_generators_and_cannot_be_changed():
    """The RANSAC pairs and orders are kept per (count, seed): the same draws as a generator made
    afresh (keeping them changes no pose), and read-only, so no caller changes them."""
    for n, seed in ((40, 0), (40, 2), (7, 0)):
        np.testing.assert_array_equal(_pairs(n, seed, 128), _draws(n, seed).integers(0, n, size=(128, 2)))
    np.testing.assert_array_equal(draw_order(40, 2), _draws(40, 2).permutation(40))
    with pytest.raises(ValueError):
        _pairs(40, 0, 128)[0, 0] = 1
    with pytest.raises(ValueError):
        draw_order(40, 2)[0] = 1


@pytest.mark.parametrize("seed", [0, 1, 5])
def test_pnp_with_outliers_in_any_draw_order(seed):
    rng = np.random.default_rng(11)
    R, C = rotvec_to_matrix(np.array([0.05, -0.2, 0.02])), np.array([0.3, -0.1, 0.2])
    X, x = landmarks_seen_from(R, C, 80, rng)
    bad = rng.choice(80, 20, replace=False)
    x[bad] += rng.uniform(20, 40, (20, 2)) * PX * rng.choice([-1, 1], (20, 2))
    R_est, C_est, inliers = pnp(X, x, None, 1.5 * PX, seed=seed)
    assert np.degrees(np.linalg.norm(matrix_to_rotvec(R_est.T @ R))) < 0.2
    assert np.linalg.norm(C_est - C) < 0.02
    # the mask is in the caller's order whatever order RANSAC saw: the outliers are the ones left out
    assert not inliers[bad].any() and inliers.sum() >= 55
