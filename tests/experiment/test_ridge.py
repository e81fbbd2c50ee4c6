import numpy as np
import pytest

from playful.experiment.ridge import fit_ridge, mse


def test_ridge_recovers_a_linear_map_and_chooses_a_small_penalty():
    rng = np.random.default_rng(0)
    w = rng.normal(size=(5, 3))
    x = rng.normal(size=(400, 5)) * [1, 10, 0.1, 3, 1] + 7  # scales and offsets the standardisation absorbs
    y = x @ w + 2.0 + rng.normal(scale=0.01, size=(400, 3))
    fit = fit_ridge(x[:300], y[:300], x[300:], y[300:])
    assert fit.penalty <= 1e-2
    assert mse(fit.predict(x[300:]), y[300:]) < 2e-4  # the noise is 1e-4


def test_ridge_on_pure_noise_shrinks_to_the_mean():
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(60, 40)), rng.normal(size=(60, 3))
    fit = fit_ridge(x[:40], y[:40], x[40:], y[40:])
    assert fit.penalty >= 1.0  # 40 features on 40 samples: an unpenalised fit only memorises
    pred = fit.predict(x[40:])
    assert np.abs(pred - y[:40].mean(axis=0)).max() < 0.5


def test_ridge_refuses_too_few_samples():
    with pytest.raises(ValueError, match="at least 2 train"):
        fit_ridge(np.zeros((1, 2)), np.zeros((1, 3)), np.zeros((1, 2)), np.zeros((1, 3)))


def test_one_overall_scale_keeps_a_nearly_constant_feature_small_off_distribution():
    rng = np.random.default_rng(2)
    x = np.c_[rng.normal(size=200), 1e-6 * rng.normal(size=200)]  # the second unit barely moves on train
    y = x[:, :1] @ np.ones((1, 3))
    shifted = np.array([[0.0, 1.0]])  # where it does move: another room
    per_feature = fit_ridge(x[:150], y[:150], x[150:], y[150:]).predict(shifted)
    overall = fit_ridge(x[:150], y[:150], x[150:], y[150:], per_feature=False).predict(shifted)
    assert np.abs(overall).max() < 1.0 < np.abs(per_feature).max()
