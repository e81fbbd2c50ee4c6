"""Statistics over seeds and test recordings, computed from results, never written by hand.

- ``mean_ci``: a mean over seeds with a Student-t interval.
- ``paired_bootstrap``: the mean paired difference of two arms (same seed index, same test
  recordings) with a two-way percentile bootstrap that resamples seeds and recordings.
- ``trend_bootstrap``: the OLS slope of per-level means against ``x``, bootstrapped the same way.

Seeds and recordings are both resampled because both are samples: another seed gives
another network, another recording another test scene. numpy only (scipy is not a dependency),
so the t quantile is computed here from the regularized incomplete beta function.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["Interval", "mean_ci", "paired_bootstrap", "student_t_quantile", "trend_bootstrap"]


@dataclass(frozen=True)
class Interval:
    """A point estimate with a two-sided interval; ``n`` counts seeds (values for ``mean_ci``).

    ``low``/``high`` are None when the data cannot give an interval (a single value).
    """

    estimate: float
    low: float | None
    high: float | None
    n: int

    @property
    def below_zero(self) -> bool:
        return self.high is not None and self.high < 0

    @property
    def above_zero(self) -> bool:
        return self.low is not None and self.low > 0

    @property
    def excludes_zero(self) -> bool:
        return self.below_zero or self.above_zero

    def to_json_dict(self) -> dict:
        return asdict(self)


# --- Student t ------------------------------------------------------------------------------


def _beta_continued_fraction(a: float, b: float, x: float) -> float:
    """The continued fraction of I_x(a, b), by the modified Lentz method (Numerical Recipes 6.4)."""
    tiny = 1e-300  # stands in for a zero denominator
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1.0)
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 1000):
        for aa in (m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
                   -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1))):
            d = 1.0 + aa * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + aa / c
            c = c if abs(c) > tiny else tiny
            h *= d * c
        if abs(d * c - 1.0) < 1e-15:
            break
    return h


def _regularized_beta(a: float, b: float, x: float) -> float:
    """I_x(a, b), the regularized incomplete beta function."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    log_front = (math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b)
                 + a * math.log(x) + b * math.log1p(-x))
    # the fraction converges fast only on this side of the mean; use the symmetry otherwise
    if x < (a + 1.0) / (a + b + 2.0):
        return math.exp(log_front) * _beta_continued_fraction(a, b, x) / a
    return 1.0 - math.exp(log_front) * _beta_continued_fraction(b, a, 1.0 - x) / b


def _t_upper_tail(t: float, df: int) -> float:
    """P(T > t) for t >= 0."""
    return 0.5 * _regularized_beta(df / 2.0, 0.5, df / (df + t * t))


def student_t_quantile(p: float, df: int) -> float:
    """The Student-t inverse CDF: t such that P(T <= t) = p, with ``df`` degrees of freedom."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"p={p!r} must lie strictly between 0 and 1")
    if int(df) != df or df < 1:
        raise ValueError(f"df={df!r} must be a positive integer")
    if p == 0.5:
        return 0.0
    if p < 0.5:
        return -student_t_quantile(1.0 - p, df)
    tail = 1.0 - p  # solved on the tail, which keeps its precision where p is close to 1
    low, high = 0.0, 1.0
    while _t_upper_tail(high, df) > tail:
        low, high = high, 2.0 * high
    for _ in range(200):
        mid = 0.5 * (low + high)
        if _t_upper_tail(mid, df) > tail:
            low = mid
        else:
            high = mid
        if high - low <= 1e-13 * high:
            break
    return 0.5 * (low + high)


# --- intervals ------------------------------------------------------------------------------


def _check_level(level: float) -> None:
    if not 0.0 < level < 1.0:
        raise ValueError(f"level={level!r} must lie strictly between 0 and 1, e.g. 0.95")


def _finite(name: str, values: np.ndarray) -> np.ndarray:
    bad = np.argwhere(~np.isfinite(values))
    if len(bad):
        shown = ", ".join(f"{tuple(int(i) for i in idx)}={values[tuple(idx)]!r}" for idx in bad[:5])
        raise ValueError(f"{name} holds {len(bad)} non-finite value(s) at {shown}; "
                         "exclude crashed runs before computing statistics")
    return values


def mean_ci(values, level: float = 0.95) -> Interval:
    """The mean of ``values`` (one per seed) with a t-interval (df = n - 1, sd with ddof=1)."""
    _check_level(level)
    x = _finite("values", np.asarray(values, dtype=float).reshape(-1))
    if x.size == 0:
        raise ValueError("mean_ci needs at least one value, got none")
    mean = float(x.mean())
    if x.size == 1:
        return Interval(mean, None, None, 1)
    half = student_t_quantile(0.5 + level / 2.0, x.size - 1) * float(x.std(ddof=1)) / math.sqrt(x.size)
    return Interval(mean, mean - half, mean + half, int(x.size))


def _weights(weights, recordings: int) -> np.ndarray:
    if weights is None:
        return np.ones(recordings)
    w = _finite("weights", np.asarray(weights, dtype=float))
    if w.shape != (recordings,):
        raise ValueError(f"weights have shape {w.shape}; expected ({recordings},), one per recording")
    if np.any(w <= 0):
        raise ValueError(f"weights must be positive (samples per recording), got {w.tolist()}")
    return w


def _draws(rng: np.random.Generator, seeds: int, recordings: int, resamples: int):
    """How often each seed and each recording is drawn, per resample: (B, S) and (B, R).

    Counts are equivalent to drawing indices with replacement and let the statistic be
    recomputed with two matrix products instead of gathering (B, S, R) arrays.
    """
    seed_counts = rng.multinomial(seeds, np.full(seeds, 1.0 / seeds), size=resamples)
    recording_counts = rng.multinomial(recordings, np.full(recordings, 1.0 / recordings), size=resamples)
    return seed_counts.astype(float), recording_counts.astype(float)


def _level_means(y: np.ndarray, seed_counts: np.ndarray, recording_weights: np.ndarray) -> np.ndarray:
    """Weighted means over seeds and recordings of y (L, S, R), per resample: (B, L).

    seed_counts (B, S); recording_weights (B, R) = draw counts x samples per recording.
    """
    summed = np.einsum("bs,lsr->blr", seed_counts, y)  # (B, L, R)
    numerator = np.einsum("blr,br->bl", summed, recording_weights)
    denominator = seed_counts.sum(axis=1) * recording_weights.sum(axis=1)  # (B,)
    return numerator / denominator[:, None]


def _bootstrap(y: np.ndarray, weights, statistic, resamples: int, level: float, seed: int) -> Interval:
    """Two-way percentile bootstrap of ``statistic((B, L) level means) -> (B,)`` over y (L, S, R)."""
    _check_level(level)
    if resamples < 1:
        raise ValueError(f"resamples={resamples!r} must be at least 1")
    _, seeds, recordings = y.shape
    if seeds == 0 or recordings == 0:
        raise ValueError(f"need at least one seed and one recording, got shape {y.shape}")
    w = _weights(weights, recordings)
    estimate = float(statistic(_level_means(y, np.ones((1, seeds)), w[None, :]))[0])
    seed_counts, recording_counts = _draws(np.random.default_rng(seed), seeds, recordings, resamples)
    replicates = statistic(_level_means(y, seed_counts, recording_counts * w))
    low, high = np.quantile(replicates, [0.5 - level / 2.0, 0.5 + level / 2.0])
    return Interval(estimate, float(low), float(high), int(seeds))


def paired_bootstrap(a, b, *, weights=None, resamples: int = 10_000, level: float = 0.95,
                     seed: int = 0) -> Interval:
    """The (weighted) mean of a - b over seeds and recordings, with a two-way bootstrap CI.

    ``a``, ``b``: (seeds, recordings) per-recording MSE of two arms, row i of both trained with
    the same seed index; ``weights``: (recordings,) samples per recording, default equal.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 2:
        raise ValueError(f"a and b must both have shape (seeds, recordings); got {a.shape} and {b.shape}")
    d = _finite("a - b", a - b)[None]  # (1, S, R)
    return _bootstrap(d, weights, lambda means: means[:, 0], resamples, level, seed)


def trend_bootstrap(x, y, *, weights=None, resamples: int = 10_000, level: float = 0.95,
                    seed: int = 0) -> Interval:
    """The OLS slope of per-level (weighted) mean y against x, with a two-way bootstrap CI.

    ``x``: (levels,); ``y``: (levels, seeds, recordings). Each resample draws one set of seeds
    and recordings shared by every level, so the levels stay paired.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.ndim != 1 or y.ndim != 3 or y.shape[0] != x.shape[0]:
        raise ValueError(f"x must have shape (levels,) and y (levels, seeds, recordings); "
                         f"got {x.shape} and {y.shape}")
    _finite("x", x)
    _finite("y", y)
    centred = x - x.mean()
    spread = float(centred @ centred)
    if x.size < 2 or spread == 0.0:
        raise ValueError(f"a slope needs at least two distinct x values, got {x.tolist()}")
    # minus the first level: the same slope (centred sums to 0), but exactly 0 for equal levels
    # instead of rounding noise of one sign, which would read as a trend
    return _bootstrap(y, weights, lambda means: (means - means[:, :1]) @ centred / spread,
                      resamples, level, seed)
