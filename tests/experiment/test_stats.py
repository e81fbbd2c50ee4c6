"""Statistics on inputs whose answers are known: t quantiles, t-intervals, bootstrap CIs and slopes."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from playful.experiment.stats import Interval, mean_ci, paired_bootstrap, student_t_quantile, trend_bootstrap

# ---------------------------------------------------------------- Student t


@pytest.mark.parametrize(("p", "df", "expected"), [
    (0.975, 1, 12.7062), (0.975, 2, 4.3027), (0.975, 4, 2.7764), (0.975, 30, 2.0423),
    (0.95, 10, 1.8125), (0.995, 5, 4.0321), (0.975, 10**6, 1.9600),
])
def test_t_quantile_matches_tables(p, df, expected):
    assert student_t_quantile(p, df) == pytest.approx(expected, abs=1e-4)


@pytest.mark.parametrize("p", [0.51, 0.6, 0.9, 0.99, 0.9999])
def test_t_quantile_closed_forms(p):
    # df=1 is Cauchy, df=2 has t = (2p - 1) / sqrt(2p(1 - p))
    assert student_t_quantile(p, 1) == pytest.approx(math.tan(math.pi * (p - 0.5)), rel=1e-9)
    assert student_t_quantile(p, 2) == pytest.approx((2 * p - 1) / math.sqrt(2 * p * (1 - p)), rel=1e-9)


@pytest.mark.parametrize("df", [1, 3, 7, 50])
def test_t_quantile_is_symmetric(df):
    assert student_t_quantile(0.5, df) == 0.0
    for p in (0.6, 0.9, 0.975):
        assert student_t_quantile(1 - p, df) == pytest.approx(-student_t_quantile(p, df), rel=1e-12)


@pytest.mark.parametrize(("p", "df"), [(0.0, 3), (1.0, 3), (0.5, 0), (0.5, 2.5)])
def test_t_quantile_rejects_bad_arguments(p, df):
    with pytest.raises(ValueError):
        student_t_quantile(p, df)


# ---------------------------------------------------------------- mean_ci


def test_mean_ci_matches_hand_computation():
    values = [0.10, 0.12, 0.17]
    mean = sum(values) / 3
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / 2)
    half = 4.302652729749 * sd / math.sqrt(3)  # t(0.975, 2)
    ci = mean_ci(values)
    assert ci.n == 3
    assert ci.estimate == pytest.approx(mean, rel=1e-12)
    assert ci.low == pytest.approx(mean - half, rel=1e-9)
    assert ci.high == pytest.approx(mean + half, rel=1e-9)


def test_mean_ci_other_level():
    ci = mean_ci([1.0, 2.0, 3.0, 4.0, 5.0], level=0.90)
    half = 2.131847 * math.sqrt(2.5) / math.sqrt(5)  # t(0.95, 4)
    assert (ci.low, ci.high) == pytest.approx((3 - half, 3 + half), rel=1e-6)


def test_mean_ci_single_value_has_no_bounds():
    assert mean_ci([0.3]) == Interval(0.3, None, None, 1)
    assert not mean_ci([0.3]).excludes_zero


def test_mean_ci_rejects_empty_and_non_finite():
    with pytest.raises(ValueError, match="at least one"):
        mean_ci([])
    with pytest.raises(ValueError, match=r"nan"):
        mean_ci([0.1, float("nan"), 0.2])
    with pytest.raises(ValueError, match=r"inf"):
        mean_ci([0.1, float("inf")])


def test_interval_sides_and_json():
    below, above, across = Interval(-1, -2, -0.5, 3), Interval(1, 0.5, 2, 3), Interval(0, -1, 1, 3)
    assert below.below_zero and below.excludes_zero and not below.above_zero
    assert above.above_zero and above.excludes_zero and not above.below_zero
    assert not across.excludes_zero
    assert below.to_json_dict() == {"estimate": -1, "low": -2, "high": -0.5, "n": 3}


# ---------------------------------------------------------------- paired bootstrap


def test_consistent_shift_lies_below_zero():
    rng = np.random.default_rng(1)
    a = rng.uniform(0.05, 0.2, size=(3, 12))
    b = a + 0.01 + rng.normal(0, 0.002, size=(3, 12))
    ci = paired_bootstrap(a, b)
    assert ci.below_zero and ci.excludes_zero and ci.n == 3
    assert ci.estimate == pytest.approx(float((a - b).mean()), rel=1e-12)
    assert ci.low < ci.estimate < ci.high


def test_symmetric_noise_contains_zero():
    rng = np.random.default_rng(2)
    noise = rng.normal(0, 0.01, size=(3, 6))
    a = rng.uniform(0.05, 0.2, size=(3, 12))
    b = a + np.concatenate([noise, -noise], axis=1)  # differences symmetric about exactly 0
    ci = paired_bootstrap(a, b)
    assert ci.estimate == pytest.approx(0.0, abs=1e-15)
    assert ci.low < 0 < ci.high and not ci.excludes_zero


def test_estimate_is_the_weighted_mean():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(2, 4)), rng.normal(size=(2, 4))
    w = np.array([10.0, 1.0, 5.0, 2.0])
    hand = sum(w[r] * (a[s, r] - b[s, r]) for s in range(2) for r in range(4)) / (2 * w.sum())
    assert paired_bootstrap(a, b, weights=w).estimate == pytest.approx(hand, rel=1e-12)
    assert paired_bootstrap(a, b).estimate == pytest.approx(float((a - b).mean()), rel=1e-12)


def test_seeds_are_resampled():
    # d depends on the seed only: (-1, 0, 1); the mean of 3 draws is -1 with chance 1/27 > 2.5 %
    d = np.repeat([[-1.0], [0.0], [1.0]], 5, axis=1)
    ci = paired_bootstrap(d, np.zeros_like(d))
    assert (ci.low, ci.estimate, ci.high) == (-1.0, 0.0, 1.0)


def test_recordings_are_resampled():
    d = np.repeat([[-1.0, 0.0, 1.0]], 4, axis=0)  # d depends on the recording only
    ci = paired_bootstrap(d, np.zeros_like(d))
    assert (ci.low, ci.estimate, ci.high) == (-1.0, 0.0, 1.0)


def test_one_seed_width_matches_the_standard_error():
    # one seed: only recordings vary, so the 95 % CI is about mean +- 1.96 sd / sqrt(R)
    d = np.random.default_rng(4).normal(0, 1, size=(1, 400))
    ci = paired_bootstrap(d, np.zeros_like(d))
    assert ci.high - ci.low == pytest.approx(2 * 1.96 * d.std() / 20, rel=0.1)


def test_bootstrap_is_deterministic_for_a_seed():
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(3, 12)), rng.normal(size=(3, 12))
    assert paired_bootstrap(a, b, seed=7) == paired_bootstrap(a, b, seed=7)
    assert paired_bootstrap(a, b, seed=7).low != paired_bootstrap(a, b, seed=8).low


def test_width_shrinks_with_more_recordings():
    rng = np.random.default_rng(6)
    widths = []
    for recordings in (6, 48):
        d = rng.normal(-0.01, 0.02, size=(3, recordings))
        ci = paired_bootstrap(d, np.zeros_like(d))
        widths.append(ci.high - ci.low)
    assert widths[1] < 0.6 * widths[0]


def test_bootstrap_is_fast():
    rng = np.random.default_rng(7)
    a, b = rng.normal(size=(3, 12)), rng.normal(size=(3, 12))
    start = time.perf_counter()
    paired_bootstrap(a, b, resamples=10_000)
    assert time.perf_counter() - start < 1.0


def test_bootstrap_rejects_bad_inputs():
    a = np.zeros((3, 4))
    with pytest.raises(ValueError, match="shape"):
        paired_bootstrap(a, np.zeros((3, 5)))
    with pytest.raises(ValueError, match="weights"):
        paired_bootstrap(a, a, weights=np.ones(3))
    with pytest.raises(ValueError, match="positive"):
        paired_bootstrap(a, a, weights=np.array([1.0, 0.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="non-finite"):
        paired_bootstrap(a, np.full((3, 4), np.nan))
    with pytest.raises(ValueError, match="level"):
        paired_bootstrap(a, a, level=95)


# ---------------------------------------------------------------- trend


X = np.log10([1, 10, 25, 50, 100])


def test_decreasing_trend_lies_below_zero():
    rng = np.random.default_rng(8)
    y = 0.2 - 0.02 * X[:, None, None] + rng.normal(0, 0.005, size=(5, 3, 12))
    ci = trend_bootstrap(X, y)
    assert ci.below_zero and ci.n == 3
    assert ci.estimate == pytest.approx(np.polyfit(X, y.mean(axis=(1, 2)), 1)[0], rel=1e-9)


def test_flat_trend_contains_zero():
    rng = np.random.default_rng(9)
    noise = rng.normal(0, 0.01, size=(3, 6))
    y = 0.2 + np.broadcast_to(np.concatenate([noise, -noise], axis=1), (5, 3, 12))
    ci = trend_bootstrap(X, y + rng.normal(0, 0.001, size=(5, 3, 12)))
    assert ci.low < 0 < ci.high


def test_equal_levels_give_exactly_zero():
    y = np.broadcast_to(np.random.default_rng(11).normal(0.2, 0.01, size=(3, 12)), (5, 3, 12))
    assert trend_bootstrap(X, y) == Interval(0.0, 0.0, 0.0, 3)  # not rounding noise of one sign


def test_trend_weighted_estimate():
    rng = np.random.default_rng(10)
    y = rng.normal(size=(3, 2, 4))
    w = np.array([1.0, 3.0, 2.0, 4.0])
    x = np.array([0.0, 1.0, 3.0])
    means = (y * w).sum(axis=(1, 2)) / (2 * w.sum())
    assert trend_bootstrap(x, y, weights=w).estimate == pytest.approx(np.polyfit(x, means, 1)[0], rel=1e-9)


def test_trend_rejects_bad_inputs():
    with pytest.raises(ValueError, match="shape"):
        trend_bootstrap(X, np.zeros((4, 3, 12)))
    with pytest.raises(ValueError, match="distinct"):
        trend_bootstrap(np.ones(5), np.zeros((5, 3, 12)))
