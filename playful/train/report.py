"""Pictures and tables for ``report.md``: action arrows on test frames, learning curves, the results table.

Everything is drawn with OpenCV + numpy (no plotting library), in RGB uint8, so
that ``play demo`` can write its report on any machine that can train.

* ``action_arrows`` is the paper's Figure 4: test frames with the true action
  (green, thick) and the predicted one (red, thin) drawn from the tile centre.
* ``learning_curves`` is a plain line chart of (step, loss) per run.
* ``results_table`` is Table 1 as markdown: tasks x methods, test MSE, best in bold.
* ``write_png`` writes a picture atomically.

Actions are camera-frame translations (OpenCV: x right, y down, z forward), so
the image-plane part (x, y) maps straight onto pixel directions.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np

__all__ = ["action_arrows", "learning_curves", "results_table", "write_png"]

TRUE_COLOUR = (0, 220, 0)  # RGB; the true action is also drawn thicker, so the pair survives colour blindness
PRED_COLOUR = (255, 40, 40)
FONT = cv2.FONT_HERSHEY_SIMPLEX
ARROW_SCALE = 0.4  # an xy norm of 1 spans 40% of the tile
ARROW_MAX = 0.45  # longest arrow, as a fraction of the tile, so its tip stays inside
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]  # tab10, RGB


# ---------------------------------------------------------------- action arrows

def _to_numpy(x) -> np.ndarray:
    # Duck-typed, so this module does not import torch just to read tensors.
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _frames_hwc(images) -> np.ndarray:
    """(N, H, W, 3) uint8 from (N, H, W, 3) or (N, 3, H, W), numpy or torch."""
    a = _to_numpy(images)
    if a.ndim != 4:
        raise ValueError(f"images must be (N, H, W, 3) or (N, 3, H, W), got shape {a.shape}")
    if a.shape[1] == 3 and a.shape[-1] != 3:
        a = a.transpose(0, 2, 3, 1)
    if a.shape[-1] != 3:
        raise ValueError(f"images must have 3 channels, got shape {a.shape}")
    if a.dtype != np.uint8:
        raise ValueError(f"images must be uint8, got {a.dtype}")
    return a


def _actions(x, n: int, what: str) -> np.ndarray:
    a = _to_numpy(x).astype(np.float64)
    if a.shape != (n, 3):
        raise ValueError(f"{what} must be ({n}, 3) to match the images, got shape {a.shape}")
    return a


def _letterbox(frame: np.ndarray, tile: int) -> np.ndarray:
    """The frame scaled to fit tile x tile, aspect kept, centred on black."""
    h, w = frame.shape[:2]
    s = tile / max(h, w)
    nw, nh = max(1, round(w * s)), max(1, round(h * s))
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    out = np.zeros((tile, tile, 3), np.uint8)
    y0, x0 = (tile - nh) // 2, (tile - nw) // 2
    out[y0:y0 + nh, x0:x0 + nw] = cv2.resize(np.ascontiguousarray(frame), (nw, nh), interpolation=interp)
    return out


def _arrow_end(action: np.ndarray, tile: int) -> tuple[float, float] | None:
    """Tip of the arrow for this action (pixels), or None when there is nothing to draw."""
    x, y = float(action[0]), float(action[1])
    norm = math.hypot(x, y)
    if not math.isfinite(norm):
        return None
    length = min(norm * ARROW_SCALE * tile, ARROW_MAX * tile)
    c = tile / 2
    if norm == 0 or length < 1:
        return c, c  # drawn as a dot: no sideways motion
    return c + x / norm * length, c + y / norm * length


def _draw_arrow(img, end, colour, thickness: int) -> None:
    c = img.shape[0] / 2
    p0 = (round(c * 16), round(c * 16))  # shift=4: sub-pixel positions
    p1 = (round(end[0] * 16), round(end[1] * 16))
    length = math.hypot(end[0] - c, end[1] - c)
    if length < 1:
        cv2.circle(img, p0, (thickness + 1) * 16, colour, -1, cv2.LINE_AA, 4)
        return
    tip = min(0.35, max(6.0, img.shape[0] / 24) / length)  # tip length in pixels, not a fraction of the arrow
    cv2.arrowedLine(img, p0, p1, colour, thickness, cv2.LINE_AA, 4, tip)


def _arrow_tile(frame, pred, true, tile: int) -> np.ndarray:
    img = _letterbox(frame, tile)
    thick = max(2, tile // 48)
    ends = [(_arrow_end(true, tile), TRUE_COLOUR, thick + 1), (_arrow_end(pred, tile), PRED_COLOUR, thick)]
    # Dark outlines first, then both colours, so that neither arrow's outline cuts into the other.
    for end, _, t in ends:
        if end is not None:
            _draw_arrow(img, end, (0, 0, 0), t + 2)
    for end, colour, t in ends:
        if end is not None:
            _draw_arrow(img, end, colour, t)
    return img


def _text_scale(tile: int) -> tuple[float, int]:
    """Font scale that fits 'z +0.00  z +0.00' in a tile, and the matching line height."""
    (w, _), _ = cv2.getTextSize("z +0.00  z +0.00", FONT, 1.0, 1)
    scale = min(0.45, (tile - 8) / w)
    return scale, max(10, math.ceil(scale * 40))


def _put(img, text: str, org, scale: float, colour) -> None:
    cv2.putText(img, text, (int(org[0]), int(org[1])), FONT, scale, colour, 1, cv2.LINE_AA)


def _z_text(v: float) -> str:
    return f"z {v:+.2f}" if math.isfinite(v) else "z  n/a"


def _caption(pred_z: float, true_z: float, label: str | None, tile: int) -> np.ndarray:
    """Strip under a tile: true z (green, left), predicted z (red, right), then the label."""
    scale, line = _text_scale(tile)
    strip = np.zeros((line * (1 if label is None else 2), tile, 3), np.uint8)
    base = line - max(2, line // 4)
    _put(strip, _z_text(true_z), (3, base), scale, TRUE_COLOUR)
    pred = _z_text(pred_z)
    (w, _), _ = cv2.getTextSize(pred, FONT, scale, 1)
    _put(strip, pred, (tile - w - 3, base), scale, PRED_COLOUR)
    if label is not None:
        _put(strip, label, (3, base + line), scale, (235, 235, 235))
    return strip


def _arrow_legend(width: int, tile: int) -> np.ndarray:
    """Top strip: what green, red and the z numbers mean; items that do not fit are left off."""
    scale, line = _text_scale(tile)
    strip = np.full((line + 6, width, 3), 40, np.uint8)
    mid, x = (line + 6) // 2, 6
    items = [(TRUE_COLOUR, "true"), (PRED_COLOUR, "predicted"), (None, "arrow: x,y   z: forward")]
    for colour, text in items:
        (w, _), _ = cv2.getTextSize(text, FONT, scale, 1)
        need = w + (26 if colour else 0)
        if x + need > width:
            break
        if colour:
            cv2.line(strip, (x, mid), (x + 18, mid), colour, 3, cv2.LINE_AA)
            x += 24
        _put(strip, text, (x, mid + line // 3), scale, (235, 235, 235))
        x += w + 14
    return strip


def action_arrows(images, predicted, true, *, labels: list[str] | None = None, columns: int = 4,
                  tile: int = 192) -> np.ndarray:
    """A grid image (H, W, 3) uint8 RGB of frames with the true (green) and predicted (red) action.

    ``images`` is (N, H, W, 3) or (N, 3, H, W) uint8, numpy or torch; ``predicted``
    and ``true`` are (N, 3) camera-frame translations. Each frame is letterboxed to
    ``tile`` x ``tile``; both arrows start at its centre and point along the
    action's (x, y) part (x right, y down), an xy norm of 1 spanning 40% of the
    tile (clipped at 45%); zero sideways motion is a dot. The true arrow is the
    thicker one. The forward part z is printed under each tile, true on the left
    in green and predicted on the right in red, with ``labels[i]`` on a second
    line. A legend strip is on top. The shape is
    ``(legend + rows * (tile + caption), columns * tile, 3)``; a last row that is
    not full is padded with black tiles.
    """
    frames = _frames_hwc(images)
    n = len(frames)
    if n == 0 or columns < 1 or tile < 16:
        raise ValueError(f"need at least one frame, columns >= 1 and tile >= 16 (got {n}, {columns}, {tile})")
    pred, tru = _actions(predicted, n, "predicted"), _actions(true, n, "true")
    if labels is not None and len(labels) != n:
        raise ValueError(f"labels has {len(labels)} entries for {n} images")
    cells = []
    for i in range(n):
        cap = _caption(pred[i, 2], tru[i, 2], None if labels is None else str(labels[i]), tile)
        cell = np.concatenate([_arrow_tile(frames[i], pred[i], tru[i], tile), cap])
        cv2.rectangle(cell, (0, 0), (tile - 1, cell.shape[0] - 1), (70, 70, 70), 1)  # keeps tiles apart
        cells.append(cell)
    cells += [np.zeros_like(cells[0])] * (-n % columns)
    rows = [np.concatenate(cells[r:r + columns], axis=1) for r in range(0, len(cells), columns)]
    grid = np.concatenate(rows, axis=0)
    return np.concatenate([_arrow_legend(grid.shape[1], tile), grid])


# ---------------------------------------------------------------- learning curves

CHART_FONT = 0.45
LEGEND_LINE = 20  # pixels per legend row
MARGIN_LEFT, MARGIN_RIGHT, MARGIN_BOTTOM = 78, 24, 46


def _nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    """About n round values (1, 2, 5 x 10^k steps) within [lo, hi]."""
    if not hi > lo:
        return [lo]
    raw = (hi - lo) / n
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step - 1e-9)
    ticks = [k * step for k in range(first, math.floor(hi / step + 1e-9) + 1)]
    return [0.0 if abs(t) < step * 1e-9 else t for t in ticks]


def _log_ticks(tlo: float, thi: float) -> list[float]:
    """Tick values for a log axis spanning 10^tlo .. 10^thi: decades if 4 or more, else 1-2-5, else linear."""
    decades = [10.0 ** k for k in range(math.ceil(tlo - 1e-9), math.floor(thi + 1e-9) + 1)]
    if len(decades) >= 4:
        return decades[:: math.ceil(len(decades) / 7)]  # at most about 7 labels
    lo, hi = 10.0 ** tlo, 10.0 ** thi
    ticks = [m * 10.0 ** k for k in range(math.floor(tlo) - 1, math.ceil(thi) + 1) for m in (1, 2, 5)]
    ticks = [t for t in ticks if lo <= t <= hi]
    return ticks if len(ticks) >= 2 else [t for t in _nice_ticks(lo, hi) if t > 0]


def _fmt_tick(v: float) -> str:
    if v == int(v) and abs(v) >= 1:
        return f"{int(v / 1000)}k" if abs(v) >= 10000 and v % 1000 == 0 else str(int(v))
    return f"{v:.3g}"


def _legend_rows(items: list[tuple[int, str]], width: int) -> list[list[tuple[int, str]]]:
    """(palette index, name) items wrapped into rows that fit ``width`` pixels."""
    rows: list[list[tuple[int, str]]] = [[]]
    used = 0
    for i, name in items:
        need = 28 + cv2.getTextSize(name, FONT, CHART_FONT, 1)[0][0] + 16
        if rows[-1] and used + need > width:
            rows.append([])
            used = 0
        rows[-1].append((i, name))
        used += need
    return rows if rows[0] else []


def _plot_box(size, *, title: str, legend_rows: int) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) of the plotting area: title and legend rows above it, tick labels left and below."""
    w, h = size
    top = (34 if title else 10) + legend_rows * LEGEND_LINE + 8
    box = (MARGIN_LEFT, top, w - MARGIN_RIGHT, h - MARGIN_BOTTOM)
    if box[2] - box[0] < 40 or box[3] - box[1] < 40:
        raise ValueError(f"size {size} leaves no room to plot")
    return box


def _finite_points(points) -> np.ndarray:
    """(K, 2) float array of the (step, loss) pairs where both are finite."""
    a = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return a[np.isfinite(a).all(axis=1)]


def _y_range(vals: np.ndarray, log: bool) -> tuple[float, float]:
    """(lo, hi) of the y axis in plotted units (log10 when log), 5% padding, never empty."""
    t = np.log10(vals) if log else vals
    lo, hi = float(t.min()), float(t.max())
    if hi == lo:
        pad = 0.5 if log else (abs(lo) * 0.1 or 1.0)
        return lo - pad, hi + pad
    pad = (hi - lo) * 0.05
    return lo - pad, hi + pad


class _Axes:
    """Data -> pixel mapping of one chart; ``px`` is in 1/16 pixels, for cv2's shift=4."""

    def __init__(self, box, xr, yr, log: bool):
        self.box, self.xr, self.yr, self.log = box, xr, yr, log

    def u(self, x) -> np.ndarray:
        x0, _, x1, _ = self.box
        return x0 + (np.asarray(x, dtype=np.float64) - self.xr[0]) / (self.xr[1] - self.xr[0]) * (x1 - x0)

    def v(self, y) -> np.ndarray:
        _, y0, _, y1 = self.box
        t = np.log10(y) if self.log else np.asarray(y, dtype=np.float64)
        return y1 - (t - self.yr[0]) / (self.yr[1] - self.yr[0]) * (y1 - y0)

    def px(self, x, y) -> np.ndarray:
        return np.round(np.stack([self.u(x), self.v(y)], -1) * 16).astype(np.int32)


def _draw_grid(img, ax: _Axes) -> None:
    """Grid lines, tick labels and the plot frame."""
    x0, y0, x1, y1 = ax.box
    dark, grid = (60, 60, 60), (225, 225, 225)
    for t in _nice_ticks(*ax.xr):
        u = round(float(ax.u(t)))
        cv2.line(img, (u, y0), (u, y1), grid, 1)
        text = _fmt_tick(t)
        w = cv2.getTextSize(text, FONT, CHART_FONT, 1)[0][0]
        _put(img, text, (u - w // 2, y1 + 18), CHART_FONT, dark)
    for t in _log_ticks(*ax.yr) if ax.log else _nice_ticks(*ax.yr):
        v = round(float(ax.v(t)))
        cv2.line(img, (x0, v), (x1, v), grid, 1)
        text = _fmt_tick(t)
        w = cv2.getTextSize(text, FONT, CHART_FONT, 1)[0][0]
        _put(img, text, (x0 - w - 6, v + 5), CHART_FONT, dark)
    cv2.rectangle(img, (x0, y0), (x1, y1), dark, 1)


def _draw_labels(img, box, title: str, log: bool, rows) -> None:
    """Title, axis names and the legend (above the plot, so it never hides a curve)."""
    x0, y0, x1, y1 = box
    dark = (30, 30, 30)
    if title:
        w = cv2.getTextSize(title, FONT, 0.65, 1)[0][0]
        cv2.putText(img, title, ((img.shape[1] - w) // 2, 24), FONT, 0.65, dark, 1, cv2.LINE_AA)
    w = cv2.getTextSize("step", FONT, CHART_FONT, 1)[0][0]
    _put(img, "step", ((x0 + x1 - w) // 2, y1 + 38), CHART_FONT, dark)
    _vertical_text(img, "loss (log)" if log else "loss", 6, (y0 + y1) // 2)
    top = y0 - 8 - len(rows) * LEGEND_LINE
    for r, row in enumerate(rows):
        x, mid = x0, top + r * LEGEND_LINE + LEGEND_LINE // 2
        for i, name in row:
            cv2.line(img, (x, mid), (x + 22, mid), PALETTE[i % len(PALETTE)], 3, cv2.LINE_AA)
            _put(img, name, (x + 28, mid + 5), CHART_FONT, dark)
            x += 28 + cv2.getTextSize(name, FONT, CHART_FONT, 1)[0][0] + 16


def _vertical_text(img, text: str, x: int, yc: int) -> None:
    """Text read bottom to top, left edge at x, centred on row yc (dark on the white background)."""
    (w, h), base = cv2.getTextSize(text, FONT, CHART_FONT, 1)
    patch = np.full((h + base + 2, w + 2, 3), 255, np.uint8)
    _put(patch, text, (1, h + 1), CHART_FONT, (30, 30, 30))
    patch = np.rot90(patch)
    y = max(0, yc - patch.shape[0] // 2)
    region = img[y:y + patch.shape[0], x:x + patch.shape[1]]
    region[...] = np.minimum(region, patch[:region.shape[0], :region.shape[1]])


def learning_curves(curves: dict[str, list[tuple[int, float]]], *, title: str = "", log_y: bool = True,
                    size=(800, 500)) -> np.ndarray:
    """A line chart (H, W, 3) uint8 RGB, ``size`` = (W, H): one polyline per curve of (step, loss).

    Points with a non-finite step or loss are skipped (the line joins their
    neighbours); curves left empty are skipped, legend included; a one-point curve
    is a dot. Nothing is smoothed. The y axis is log10 when ``log_y`` and every
    plotted loss is > 0, linear otherwise. Colours follow matplotlib's tab10 in
    the order of ``curves``; the legend sits above the plot.
    """
    # Colours follow the position in ``curves``, so a curve keeps its colour when another one is empty.
    data = [(i, str(name), _finite_points(pts)) for i, (name, pts) in enumerate(curves.items())]
    data = [d for d in data if len(d[2])]
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    rows = _legend_rows([(i, name) for i, name, _ in data], w - MARGIN_LEFT - MARGIN_RIGHT)
    box = _plot_box(size, title=title, legend_rows=len(rows))
    allpts = np.concatenate([a for _, _, a in data]) if data else np.array([[0.0, 1.0]])
    log = bool(log_y and (allpts[:, 1] > 0).all())
    xlo, xhi = float(allpts[:, 0].min()), float(allpts[:, 0].max())
    ax = _Axes(box, (xlo, xhi) if xhi > xlo else (xlo - 1, xhi + 1), _y_range(allpts[:, 1], log), log)
    _draw_grid(img, ax)
    for i, _, a in data:
        colour, p = PALETTE[i % len(PALETTE)], ax.px(a[:, 0], a[:, 1])
        if len(p) == 1:
            cv2.circle(img, tuple(int(c) for c in p[0]), 4 * 16, colour, -1, cv2.LINE_AA, 4)
        else:
            cv2.polylines(img, [p.reshape(-1, 1, 2)], False, colour, 2, cv2.LINE_AA, 4)
    _draw_labels(img, box, title, log, rows)
    if not data:
        _put(img, "no data", ((box[0] + box[2]) // 2 - 30, (box[1] + box[3]) // 2), CHART_FONT, (120, 120, 120))
    return img


# ---------------------------------------------------------------- results table

def _fmt_value(v, digits: int) -> str | None:
    """Fixed ``digits`` decimals; values too small to show that way get scientific notation."""
    if v is None:
        return None
    v = float(v)
    if not math.isfinite(v):
        return str(v)  # 'nan' / 'inf': a diverged run is worth showing, but never best
    text = f"{v:.{digits}f}"
    if v != 0 and float(text) == 0:
        text = f"{v:.{max(digits - 1, 1)}e}"
    return text


def _cell_text(name: str) -> str:
    return str(name).replace("|", "\\|")


def results_table(results: dict[str, dict[str, float | None]], *, methods: list[str], digits: int = 3) -> str:
    """Markdown table: one row per task (keys of ``results``), one column per method in ``methods`` order.

    Missing or None cells are '—'. The lowest finite value of each row is bold,
    and so is every cell that prints the same as it (ties as displayed). The
    string ends with a newline.
    """
    lines = ["| task | " + " | ".join(_cell_text(m) for m in methods) + " |",
             "| --- |" + " ---: |" * len(methods)]
    for task, row in results.items():
        vals = [row.get(m) for m in methods]
        texts = [_fmt_value(v, digits) for v in vals]
        finite = [float(v) for v in vals if v is not None and math.isfinite(float(v))]
        best = _fmt_value(min(finite), digits) if finite else None
        cells = ["—" if t is None else f"**{t}**" if t == best else t for t in texts]
        lines.append(f"| {_cell_text(task)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- PNG

def write_png(path, image: np.ndarray) -> None:
    """Write an RGB (H, W, 3) or grey (H, W) uint8 image as PNG, atomically.

    The PNG goes to a temporary file in the same folder, then ``os.replace``
    puts it in place, so a reader never sees half a picture. The folder must
    exist (FileNotFoundError otherwise); ValueError if the image cannot be
    encoded.
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"cannot write {path}: folder {path.parent} does not exist")
    img = np.asarray(image)
    if img.dtype != np.uint8 or not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)) or img.size == 0:
        raise ValueError(f"cannot write {path}: need a non-empty uint8 (H, W, 3) or (H, W) image, "
                         f"got {img.dtype} {img.shape}")
    bgr = img if img.ndim == 2 else img[:, :, ::-1]  # OpenCV encodes BGR
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(bgr))
    if not ok:
        raise ValueError(f"cannot write {path}: PNG encoding failed")
    # A name of our own next to the target (os.replace needs the same file system); plain open, so
    # the PNG gets the usual umask permissions.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.partial")
    try:
        tmp.write_bytes(buf.tobytes())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
