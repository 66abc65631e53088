"""Band-limited procedural patterns: mip-mapped fractal noise and box-filtered stripes.

Surfaces are textured in metres of their own coordinates. Every pattern is filtered over the pixel's footprint
(the surface length one pixel covers), so a distant facade does not shimmer from frame to frame and a warped frame
matches its neighbour: noise is read from a mip pyramid with trilinear interpolation (Williams, "Pyramidal
parametrics", SIGGRAPH 1983) and stripes are the exact box filter of a square wave.
"""

from __future__ import annotations

from functools import cache

import numpy as np

TILE = 256  # texels per side of the periodic noise tile


def bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray, wrap: bool = False) -> np.ndarray:
    """Samples ``image`` at fractional pixel coordinates with bilinear interpolation.

    Args:
        image: ``(H, W)`` or ``(H, W, C)`` array.
        x: column coordinates (any shape; pixel ``i`` is centred at ``i``).
        y: row coordinates, same shape as ``x``.
        wrap: periodic image (a texture tile) if True; otherwise coordinates are clamped to the border.

    Returns:
        ``x.shape`` (or ``x.shape + (C,)``) float32 samples.
    """
    H, W = image.shape[:2]
    x0, y0 = np.floor(x), np.floor(y)
    wx, wy = (x - x0).astype(np.float32), (y - y0).astype(np.float32)
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    if wrap:
        xs, ys = (x0 % W, (x0 + 1) % W), (y0 % H, (y0 + 1) % H)
    else:
        xs = (np.clip(x0, 0, W - 1), np.clip(x0 + 1, 0, W - 1))
        ys = (np.clip(y0, 0, H - 1), np.clip(y0 + 1, 0, H - 1))
    if image.ndim == 3:
        wx, wy = wx[..., None], wy[..., None]
    top = image[ys[0], xs[0]] * (1 - wx) + image[ys[0], xs[1]] * wx
    bottom = image[ys[1], xs[0]] * (1 - wx) + image[ys[1], xs[1]] * wx
    return (top * (1 - wy) + bottom * wy).astype(np.float32)


@cache
def pyramid() -> tuple[np.ndarray, np.ndarray]:
    """The noise tile's mip pyramid, flattened: ``(values, offsets)``; level ``l`` is ``TILE >> l`` square.

    The tile is fractal value noise (octaves of periodic random grids of 4 to 256 cells, amplitude 0.8 times per
    octave), rescaled to ``[0, 1]``; the same fixed tile serves every scene (surfaces differ by their offsets).
    """
    rng = np.random.default_rng(20240611)
    tile = np.zeros((TILE, TILE), np.float32)
    coords = np.arange(TILE, dtype=np.float32)
    for octave, cells in enumerate((4, 8, 16, 32, 64, 128, 256)):
        grid = rng.random((cells, cells)).astype(np.float32)
        c = coords * cells / TILE
        tile += 0.8**octave * bilinear(grid, *np.meshgrid(c, c), wrap=True)
    tile = (tile - tile.min()) / (tile.max() - tile.min())
    levels = [tile]
    while levels[-1].shape[0] > 1:
        t = levels[-1]
        levels.append(0.25 * (t[0::2, 0::2] + t[1::2, 0::2] + t[0::2, 1::2] + t[1::2, 1::2]))
    offsets = np.cumsum([0] + [t.size for t in levels[:-1]]).astype(np.int32)
    return np.concatenate([t.ravel() for t in levels]), offsets


def noise(u: np.ndarray, v: np.ndarray, cell: float, footprint: np.ndarray) -> np.ndarray:
    """Fractal noise in ``[0, 1]`` (mean about 0.5) at surface coordinates ``(u, v)``, filtered over the footprint.

    Args:
        u: ``(n,)`` first surface coordinate (metres).
        v: ``(n,)`` second surface coordinate (metres).
        cell: size of one texel of the finest octave (metres); the pattern repeats every ``TILE * cell``.
        footprint: ``(n,)`` surface length covered by one pixel (metres).

    Returns:
        ``(n,)`` float32 values.
    """
    values, offsets = pyramid()
    level = np.minimum(np.log2(np.maximum(footprint / cell, 1.0)), np.log2(TILE) - 1e-3).astype(np.float32)
    low = level.astype(np.int32)
    frac = level - low
    uc, vc = (u / cell).astype(np.float32), (v / cell).astype(np.float32)
    out = np.zeros(u.shape, np.float32)
    for lv, weight in ((low, 1.0 - frac), (low + 1, frac)):
        size = TILE >> lv
        mask = size - 1  # sizes are powers of two: "& mask" wraps negative indices too
        x, y = np.ldexp(uc, -lv) - 0.5, np.ldexp(vc, -lv) - 0.5  # texel coordinates at level lv
        x0, y0 = np.floor(x), np.floor(y)
        wx, wy = x - x0, y - y0
        xi, yi = x0.astype(np.int32), y0.astype(np.int32)
        x1, x0i = (xi + 1) & mask, xi & mask
        row0 = offsets[lv] + (yi & mask) * size
        row1 = offsets[lv] + ((yi + 1) & mask) * size
        a, b = values[row0 + x0i], values[row0 + x1]
        c, d = values[row1 + x0i], values[row1 + x1]
        top, bottom = a + (b - a) * wx, c + (d - c) * wx
        out += weight * (top + (bottom - top) * wy)
    return out


def stripes(x: np.ndarray, period: np.ndarray | float, duty: np.ndarray | float, width: np.ndarray,
            phase: np.ndarray | float = 0.0) -> np.ndarray:
    """Box-filtered square wave: the fraction of ``[x - width/2, x + width/2]`` that is "on".

    The wave is on for ``x - phase`` in ``[k * period, k * period + duty * period)``.

    Args:
        x: ``(n,)`` coordinates (metres).
        period: period of the wave.
        duty: fraction of each period that is on.
        width: ``(n,)`` filter width (the pixel footprint).
        phase: shift of the wave.

    Returns:
        ``(n,)`` float32 coverage in ``[0, 1]``.
    """
    on = duty * period

    def integral(t: np.ndarray) -> np.ndarray:  # of the square wave from 0 to t
        k = np.floor(t / period)
        return k * on + np.minimum(t - k * period, on)

    w = np.maximum(width, 1e-4)
    return ((integral(x - phase + w / 2) - integral(x - phase - w / 2)) / w).astype(np.float32)


def band(x: np.ndarray, low: np.ndarray | float, high: np.ndarray | float, width: np.ndarray) -> np.ndarray:
    """Box-filtered indicator of ``low <= x < high``: the fraction of ``[x - width/2, x + width/2]`` inside."""
    w = np.maximum(width, 1e-4)
    return (np.clip(np.minimum(x + w / 2, high) - np.maximum(x - w / 2, low), 0.0, None) / w).astype(np.float32)
