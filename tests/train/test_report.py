"""The report pictures and table: arrows point the right way, curves go the right way, the table is exact."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from playful.train import report
from playful.train.report import action_arrows, learning_curves, results_table, write_png


def colour_mask(img: np.ndarray, rgb, tol: int = 40) -> np.ndarray:
    return (np.abs(img.astype(int) - np.array(rgb)).max(axis=2) <= tol)


def layout(columns: int, tile: int, labels: bool = False) -> tuple[int, int]:
    """(legend height, cell height) measured from one- and two-row grids."""
    frames = np.zeros((columns + 1, 40, 40, 3), np.uint8)
    acts = np.zeros((columns + 1, 3))
    lab = (lambda n: ["x"] * n) if labels else (lambda n: None)
    one = action_arrows(frames[:1], acts[:1], acts[:1], labels=lab(1), columns=columns, tile=tile)
    two = action_arrows(frames, acts, acts, labels=lab(columns + 1), columns=columns, tile=tile)
    cell = two.shape[0] - one.shape[0]
    return one.shape[0] - cell, cell


# ---------------------------------------------------------------- action arrows

def test_arrows_point_along_the_image_plane_action():
    tile = 192
    frame = np.zeros((1, 96, 128, 3), np.uint8)
    img = action_arrows(frame, [[0.0, -1.0, 0.0]], [[1.0, 0.0, 0.0]], columns=1, tile=tile)
    legend, cell = layout(1, tile)
    assert img.shape == (legend + cell, tile, 3) and img.dtype == np.uint8
    t = img[legend:legend + tile]  # the frame part of the tile; z numbers are in the caption below
    c = tile / 2
    gy, gx = np.nonzero(colour_mask(t, report.TRUE_COLOUR))
    ry, rx = np.nonzero(colour_mask(t, report.PRED_COLOUR))
    assert len(gx) > 50 and len(rx) > 50
    # true (1, 0, 0): right of the centre, on the horizontal through it, reaching 40% of the tile
    assert gx.min() >= c - 3 and np.abs(gy - c).max() <= 12
    assert abs(gx.max() - (c + 0.4 * tile)) <= 4
    # predicted (0, -1, 0): y is down, so -1 is straight up
    assert ry.max() <= c + 3 and np.abs(rx - c).max() <= 12
    assert abs(ry.min() - (c - 0.4 * tile)) <= 4


def test_arrow_length_follows_the_norm_and_is_clipped():
    tile = 160
    frame = np.zeros((2, 64, 64, 3), np.uint8)
    true = [[0.5, 0.0, 0.0], [5.0, 0.0, 0.0]]
    img = action_arrows(frame, [[0.0, 0.0, 0.0]] * 2, true, columns=2, tile=tile)
    legend, _ = layout(2, tile)
    for k, reach in enumerate([0.2 * tile, 0.45 * tile]):
        _, gx = np.nonzero(colour_mask(img[legend:legend + tile, k * tile:(k + 1) * tile], report.TRUE_COLOUR))
        assert abs(gx.max() - (tile / 2 + reach)) <= 4
        assert gx.max() < tile - 2


def test_grid_shape_and_blank_padding():
    tile = 64
    frames = np.full((5, 30, 50, 3), 128, np.uint8)
    acts = np.zeros((5, 3))
    img = action_arrows(frames, acts, acts, labels=[f"mse {i}" for i in range(5)], columns=3, tile=tile)
    legend, cell = layout(3, tile, labels=True)
    assert cell > tile
    assert img.shape == (legend + 2 * cell, 3 * tile, 3)
    assert (img[legend + cell:, 2 * tile:] == 0).all()  # the sixth cell is blank
    first = img[legend:legend + tile, :tile]
    # letterboxed: 50x30 -> 64x38 in rows 13..50, grey there (away from the centre dot), black above and below
    assert (first[18, 10:54] == 128).all() and (first[5, 10:54] == 0).all() and (first[58, 10:54] == 0).all()


def test_channel_first_torch_matches_channel_last_numpy():
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 256, (3, 48, 64, 3), dtype=np.uint8)
    pred, true = rng.normal(size=(3, 3)) * 0.5, rng.normal(size=(3, 3)) * 0.5
    a = action_arrows(frames, pred, true, columns=2, tile=96)
    b = action_arrows(torch.from_numpy(frames).permute(0, 3, 1, 2), torch.tensor(pred), torch.tensor(true),
                      columns=2, tile=96)
    c = action_arrows(frames.transpose(0, 3, 1, 2), pred, true, columns=2, tile=96)
    assert np.array_equal(a, b) and np.array_equal(a, c)


def test_bad_inputs_are_refused():
    frames = np.zeros((2, 32, 32, 3), np.uint8)
    with pytest.raises(ValueError, match="predicted"):
        action_arrows(frames, np.zeros((3, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="uint8"):
        action_arrows(frames.astype(np.float32), np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="labels"):
        action_arrows(frames, np.zeros((2, 3)), np.zeros((2, 3)), labels=["a"])


# ---------------------------------------------------------------- learning curves

def curve_pixels(img, rgb, box):
    x0, y0, x1, y1 = box
    ys, xs = np.nonzero(colour_mask(img[y0 + 2:y1 - 1, x0 + 2:x1 - 1], rgb, tol=30))
    return ys + y0 + 2, xs + x0 + 2


def test_curves_are_drawn_in_their_colours_and_direction():
    steps = np.arange(0, 1000, 10)
    curves = {"falling": [(int(s), 1.0 / (1 + s / 50)) for s in steps],
              "rising": [(int(s), 0.01 + s / 2000) for s in steps]}
    img = learning_curves(curves, title="bc", size=(800, 500))
    assert img.shape == (500, 800, 3) and img.dtype == np.uint8
    box = report._plot_box((800, 500), title="bc", legend_rows=1)
    fy, fx = curve_pixels(img, report.PALETTE[0], box)
    ry, rx = curve_pixels(img, report.PALETTE[1], box)
    assert len(fx) > 200 and len(rx) > 200
    left, right = fx < box[0] + 100, fx > box[2] - 100
    assert fy[left].mean() < fy[right].mean() - 100  # falling: high (small row) at the left
    left, right = rx < box[0] + 100, rx > box[2] - 100
    assert ry[left].mean() > ry[right].mean() + 100
    # the curves span the plot from its left edge to its right edge
    assert fx.min() < box[0] + 6 and fx.max() > box[2] - 6


def test_zero_loss_falls_back_to_linear_and_nan_is_skipped():
    pts = [(0, 1.0), (1, float("nan")), (2, 0.5), (3, float("inf")), (4, 0.0)]
    img = learning_curves({"a": pts}, log_y=True, size=(600, 400))
    box = report._plot_box((600, 400), title="", legend_rows=1)
    ys, xs = curve_pixels(img, report.PALETTE[0], box)
    assert len(xs) > 100
    # linear axis from 0 to 1: the straight line (0, 1) -> (2, 0.5) -> (4, 0) is one slope
    x0, y0, x1, y1 = box
    u = (xs - x0) / (x1 - x0)  # 0 .. 1 across steps 0 .. 4
    v = (y1 - ys) / (y1 - y0)  # 0 .. 1 up the axis, 5% padding each side
    assert np.abs(v - (0.05 + (1 - u)) / 1.1).max() < 0.03


def test_log_axis_and_odd_curves():
    pts = [(0, 1.0), (10, 0.1), (20, 0.01)]
    img = learning_curves({"log": pts, "empty": [], "dot": [(10, 0.1)]}, size=(600, 400))
    box = report._plot_box((600, 400), title="", legend_rows=1)
    ys, xs = curve_pixels(img, report.PALETTE[0], box)
    # on a log axis the three points are on one straight line
    x0, y0, x1, y1 = box
    slope = np.polyfit(xs, ys, 1)[0]
    assert slope == pytest.approx((y1 - y0) / 1.1 / (x1 - x0), rel=0.05)
    assert not colour_mask(img, report.PALETTE[1], tol=30).any()  # the empty curve is not drawn, nor in the legend
    dy, dx = curve_pixels(img, report.PALETTE[2], box)
    # the one-point curve is a dot at (10, 0.1): the middle of both axes
    assert len(dx) > 10 and abs(dx.mean() - (x0 + x1) / 2) < 3 and abs(dy.mean() - (y0 + y1) / 2) < 3


def test_no_curves_still_gives_a_chart():
    img = learning_curves({}, size=(400, 300))
    assert img.shape == (300, 400, 3)


# ---------------------------------------------------------------- results table

def test_results_table_is_exact():
    results = {
        "push": {"BC (scratch)": 0.0312, "PLAY": 0.0211, "AE": None},
        "stack": {"BC (scratch)": 0.05, "PLAY": 0.0504, "VAE": float("nan")},
    }
    table = results_table(results, methods=["BC (scratch)", "PLAY", "AE", "VAE"])
    assert table == (
        "| task | BC (scratch) | PLAY | AE | VAE |\n"
        "| --- | ---: | ---: | ---: | ---: |\n"
        "| push | 0.031 | **0.021** | — | — |\n"
        "| stack | **0.050** | **0.050** | — | nan |\n"
    )
    assert results_table({"push": {"a": 1.23456}}, methods=["a"], digits=2).splitlines()[2] == "| push | **1.23** |"


# ---------------------------------------------------------------- PNG

def test_write_png_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (21, 34, 3), dtype=np.uint8)
    path = tmp_path / "frames.png"
    write_png(path, img)
    write_png(path, img)  # replacing an existing file is fine
    back = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(back[:, :, ::-1], img)
    assert [p.name for p in tmp_path.iterdir()] == ["frames.png"]


def test_write_png_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing"):
        write_png(tmp_path / "missing" / "a.png", np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match="b.png"):
        write_png(tmp_path / "b.png", np.zeros((4, 4, 3), np.float32))
    assert list(tmp_path.iterdir()) == []
