"""Procedural surface patterns, and the texture atlas the renderer samples them from.

A pattern is a function of surface coordinates ``(s, t)`` in metres (see
``Material``). The renderer never evaluates patterns per frame: it bakes every
surface once into a tile of one RGBA atlas and looks pixels up with
``cv2.remap``. Tile texel ``j`` holds the pattern at ``s = (j + 0.5) / density``,
so surface coordinate ``s`` maps to atlas column ``x0 + s * density - 0.5``.

Colours are linear RGB in [0, 1]; the atlas stores them display-encoded
(gamma 1/2.2, "sRGB-ish") as uint8, so that a shading factor ``f`` applied in
linear light is a factor ``f ** (1 / 2.2)`` on the stored values.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from playful.synth.scene import Material

GAMMA = 2.2
PAD = 2  # texels of edge replication around each tile, so bilinear lookups never bleed


def encode(linear: np.ndarray) -> np.ndarray:
    """Linear [0, 1] colours -> display-encoded uint8, ``round(255 * c ** (1 / GAMMA))``."""
    x = np.maximum(np.asarray(linear, dtype=np.float32), np.float32(0.0))
    return cv2.convertScaleAbs(cv2.pow(x, 1.0 / GAMMA), alpha=255.0).reshape(x.shape)  # saturates at 255


def _hash01(i: np.ndarray, j: np.ndarray, seed: int) -> np.ndarray:
    """A stable per-cell random number in [0, 1) from integer cell indices (uint32 arithmetic wraps)."""
    h = i.astype(np.int32).view(np.uint32) * np.uint32(374761393)
    h += j.astype(np.int32).view(np.uint32) * np.uint32(668265263)
    h += np.uint32((seed * 2654435761) & 0xFFFFFFFF)
    h ^= h >> np.uint32(13)
    h *= np.uint32(1274126177)
    h ^= h >> np.uint32(16)
    return h.astype(np.float32) * np.float32(1.0 / 4294967296.0)


def _value_noise(s: np.ndarray, t: np.ndarray, scale: float, seed: int) -> np.ndarray:
    """Smooth lattice noise in [0, 1] with period ``scale`` (bilinear, smoothstep-eased)."""
    u, v = s / scale, t / scale
    i, j = np.floor(u), np.floor(v)
    fu, fv = u - i, v - j
    fu, fv = fu * fu * (3 - 2 * fu), fv * fv * (3 - 2 * fv)
    a, b = _hash01(i, j, seed), _hash01(i + 1, j, seed)
    c, d = _hash01(i, j + 1, seed), _hash01(i + 1, j + 1, seed)
    return (a + (b - a) * fu) * (1 - fv) + (c + (d - c) * fu) * fv


def _weights(m: Material, s: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(w, gain): mix weight of ``colour2`` and a brightness gain per texel, both like ``s``."""
    p, one = m.scale, np.ones_like(s)
    if m.pattern == "plain":
        return np.zeros_like(s), one
    if m.pattern == "checker":
        return ((np.floor(s / p) + np.floor(t / p)) % 2).astype(np.float32), one
    if m.pattern == "stripes":
        return (np.floor(2 * s / p) % 2).astype(np.float32), one
    if m.pattern == "dots":
        du, dv = s / p - np.floor(s / p) - 0.5, t / p - np.floor(t / p) - 0.5
        return (du * du + dv * dv < 0.09).astype(np.float32), one
    if m.pattern == "noise":
        n = 0.65 * _value_noise(s, t, p, m.seed) + 0.35 * _value_noise(s, t, p / 3, m.seed + 1)
        return np.clip((n - 0.2) / 0.6, 0, 1), one
    if m.pattern == "tiles":
        u, v = s / p, t / p
        grout = (u - np.floor(u) < 0.05) | (v - np.floor(v) < 0.05)
        return grout.astype(np.float32), 0.92 + 0.16 * _hash01(np.floor(u), np.floor(v), m.seed)
    if m.pattern == "bricks":
        h = p / 3  # brick length p, height p / 3, odd rows offset by half a brick
        row = np.floor(t / h)
        u = s / p + 0.5 * (row % 2)
        mortar = (u - np.floor(u) < 0.04) | (t / h - row < 0.1)
        return mortar.astype(np.float32), 0.85 + 0.3 * _hash01(np.floor(u), row, m.seed)
    # wood: planks of width p along s, grain running along t
    plank = np.floor(s / p)
    off = _hash01(plank, plank * 0 + 7, m.seed)
    grain = 0.5 + 0.5 * np.sin(2 * np.pi * (s / p * 6 + 1.5 * _value_noise(s, t, p * 2, m.seed) + 4 * off))
    seam = (s / p - plank) < 0.03
    return np.maximum(0.6 * grain, seam.astype(np.float32)), 0.9 + 0.2 * off


def evaluate(m: Material, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Linear RGB of material ``m`` at surface coordinates (metres) -> shape ``s.shape + (3,)``."""
    s = np.asarray(s, dtype=np.float32)
    t = np.asarray(t, dtype=np.float32)
    w, gain = _weights(m, s, t)
    c1 = np.asarray(m.colour, dtype=np.float32)
    c2 = np.asarray(m.colour2, dtype=np.float32)
    rgb = c1 + (c2 - c1) * w[..., None]
    return np.clip(rgb * gain[..., None], 0.0, 1.0)


def tile_grid(extent_s: float, extent_t: float, density: float) -> tuple[np.ndarray, np.ndarray]:
    """Texel-centre surface coordinates (s, t) of a tile, each (h, w) float32."""
    w = max(1, int(np.ceil(extent_s * density)))
    h = max(1, int(np.ceil(extent_t * density)))
    s = (np.arange(w, dtype=np.float32) + 0.5) / density
    t = (np.arange(h, dtype=np.float32) + 0.5) / density
    return np.broadcast_to(s, (h, w)), np.broadcast_to(t[:, None], (h, w))


@dataclass(frozen=True)
class Tile:
    """Where a tile sits in the atlas: ``(ox, oy)`` = atlas coordinate of s = t = 0, minus half a texel."""

    ox: float
    oy: float


class AtlasBuilder:
    """Collects linear-RGB tiles and shelf-packs them into one RGBA uint8 atlas."""

    def __init__(self, width: int = 4096):
        self.width = width
        self._images: list[np.ndarray] = []

    def add(self, image: np.ndarray) -> int:
        """Adds an (h, w, 3) linear RGB tile; returns its index."""
        self._images.append(np.asarray(image, dtype=np.float32))
        return len(self._images) - 1

    def build(self) -> tuple[np.ndarray, list[Tile]]:
        """-> atlas (H, W, 4) uint8 (display-encoded, alpha 255) and one Tile per added image."""
        sizes = [(im.shape[0] + 2 * PAD, im.shape[1] + 2 * PAD) for im in self._images]
        width = max([self.width] + [w for _, w in sizes])
        order = sorted(range(len(sizes)), key=lambda k: -sizes[k][0])
        places, x, y, shelf = {}, 0, 0, 0
        for k in order:  # shelves of decreasing height, left to right
            h, w = sizes[k]
            if x + w > width:
                x, y, shelf = 0, y + shelf, 0
            places[k] = (x, y)
            x, shelf = x + w, max(shelf, h)
        height = max(1, y + shelf)
        if height >= 32767 or width >= 32767:
            raise ValueError(f"texture atlas {width}x{height} is too large for cv2.remap; lower the texel density")
        atlas = np.zeros((height, width, 4), dtype=np.uint8)
        atlas[..., 3] = 255
        tiles = [Tile(0.0, 0.0)] * len(sizes)
        for k, (x0, y0) in places.items():
            _put(atlas[y0:y0 + sizes[k][0], x0:x0 + sizes[k][1], :3], encode(self._images[k]))
            tiles[k] = Tile(x0 + PAD - 0.5, y0 + PAD - 0.5)
        return atlas, tiles


def _put(slot: np.ndarray, tile: np.ndarray) -> None:
    """Writes ``tile`` into the middle of ``slot`` and repeats its edges into the PAD margin."""
    h, w = tile.shape[:2]
    slot[PAD:PAD + h, PAD:PAD + w] = tile
    slot[:PAD, PAD:PAD + w] = tile[:1]
    slot[PAD + h:, PAD:PAD + w] = tile[-1:]
    slot[:, :PAD] = slot[:, PAD:PAD + 1]
    slot[:, PAD + w:] = slot[:, PAD + w - 1:PAD + w]
