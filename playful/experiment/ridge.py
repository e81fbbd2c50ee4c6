"""Ridge regression with its penalty chosen on a validation set: the probe's and the oracle's regressor.

Features are centred on the train split's mean and scaled, per feature (``per_feature``,
for states whose parts have different units) or all by one overall spread (for a
network's features, where a unit nearly constant on train must not be blown up on
other rooms); the bias is not penalised. ``fit_ridge`` tries every penalty of ``PENALTIES`` on the train split and
keeps the one with the lowest validation MSE, so no test number ever chooses anything.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["PENALTIES", "Ridge", "RidgeScores", "fit_and_score", "fit_ridge", "mse"]

PENALTIES = tuple(10.0 ** k for k in range(-4, 5))  # relative to the number of train samples


def mse(pred: np.ndarray, true: np.ndarray) -> float:
    """Mean over samples and action components, as ``play eval`` reports it."""
    return float(np.square(np.asarray(pred, np.float64) - np.asarray(true, np.float64)).mean())


@dataclass(frozen=True)
class Ridge:
    mean: np.ndarray     # (D,) feature mean on train
    scale: np.ndarray    # (D,) feature spread on train (1 where constant)
    weights: np.ndarray  # (D, K)
    bias: np.ndarray     # (K,)
    penalty: float
    val_mse: float

    def predict(self, x: np.ndarray) -> np.ndarray:
        return ((np.asarray(x, np.float64) - self.mean) / self.scale) @ self.weights + self.bias


def fit_ridge(x_train: np.ndarray, y_train: np.ndarray, x_val: np.ndarray, y_val: np.ndarray,
              penalties: tuple[float, ...] = PENALTIES, *, per_feature: bool = True) -> Ridge:
    """The ridge fit on train whose penalty scores best on val."""
    x_train, y_train = np.asarray(x_train, np.float64), np.asarray(y_train, np.float64)
    if len(x_train) < 2 or len(x_val) < 1:
        raise ValueError(f"ridge needs at least 2 train and 1 validation samples, got {len(x_train)} and "
                         f"{len(x_val)}")
    mean = x_train.mean(axis=0)
    spread = x_train.std(axis=0)
    if per_feature:
        scale = np.where(spread > 1e-12, spread, 1.0)
    else:
        overall = float(np.sqrt(np.mean(np.square(spread))))
        scale = np.full_like(spread, overall if overall > 1e-12 else 1.0)
    z = (x_train - mean) / scale
    bias = y_train.mean(axis=0)
    # One eigendecomposition of the Gram matrix serves every penalty.
    eigenvalues, vectors = np.linalg.eigh(z.T @ z)
    projected = vectors.T @ (z.T @ (y_train - bias))
    best = None
    for penalty in penalties:
        weights = vectors @ (projected / (eigenvalues + penalty * len(z))[:, None])
        fit = Ridge(mean, scale, weights, bias, penalty, 0.0)
        score = mse(fit.predict(x_val), y_val)
        if best is None or score < best.val_mse:
            best = Ridge(mean, scale, weights, bias, penalty, score)
    return best


@dataclass(frozen=True)
class RidgeScores:
    """MSE on each split of a ridge fit on train with its penalty chosen on val."""

    train_mse: float
    val_mse: float
    test_mse: float
    penalty: float
    features: int
    samples: dict[str, int]

    def to_json_dict(self) -> dict:
        return asdict(self)


def fit_and_score(data: dict[str, tuple[np.ndarray, np.ndarray]], *, per_feature: bool) -> RidgeScores:
    """``data``: split -> (x, y) for train, val and test; fit on train, choose on val, score all three."""
    fit = fit_ridge(*data["train"], *data["val"], per_feature=per_feature)
    scores = {split: mse(fit.predict(x), y) for split, (x, y) in data.items()}
    return RidgeScores(scores["train"], scores["val"], scores["test"], fit.penalty, data["train"][0].shape[1],
                       {split: len(y) for split, (_, y) in data.items()})
