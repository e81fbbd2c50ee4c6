import pytest
import torch

from playful.experiment.diagnostics import levelled, weight_change


def test_levelled_compares_the_last_fifth_with_the_fifth_before():
    falling = [{"step": s, "loss": 100.0 - s} for s in range(1, 101)]
    flat = [{"step": s, "val_mse": 0.04} for s in range(10, 101, 10)] + [{"step": 5, "loss": 1.0}]
    f = levelled(falling, "loss")
    assert f["before"] == pytest.approx(100 - 70.5) and f["last"] == pytest.approx(100 - 90.5)
    assert f["change"] == pytest.approx((9.5 - 29.5) / 29.5)
    assert levelled(flat, "val_mse")["change"] == pytest.approx(0.0)
    assert "unavailable" in levelled(flat[:3], "val_mse")


def test_weight_change_is_relative_per_conv():
    start = {"features.0.weight": torch.ones(2, 2), "features.3.weight": torch.ones(4)}
    end = {"policy.features.0.weight": 2 * torch.ones(2, 2), "policy.features.3.weight": torch.ones(4)}
    moved = weight_change(start, end, start_prefix="features.", end_prefix="policy.features.")
    assert moved == {"conv1": pytest.approx(1.0), "conv2": pytest.approx(0.0)}
