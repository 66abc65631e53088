"""Panels: tiles of pictures with titles, one image per frame.

:func:`stage_panel` is the paper's "effect of each stage" figure (appendix, "Effect of Each MCDS-VSS Stage"): a) the
input, b) the segmentation decoded after ego-motion compensation, c) after object-motion compensation, d) after
feature fusion, e) the update gate. :func:`comparison_panel` sets a per-frame model beside the filter with the
filter's depth, residual flow and update gate. A stage a frame did not compute (the first frame has no
prediction; an ablation has no object step) is a grey tile marked "n/a".
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from torch import Tensor

from filterkit.viz.colorize import colorize_depth, colorize_flow, colorize_gate, overlay_labels, to_uint8_image

TITLE_HEIGHT = 18
"""Height in pixels of the bar above each tile that holds its title."""

MIN_TILE_WIDTH = 256
"""Tiles narrower than this are enlarged by the smallest integer factor that makes them at least this wide, nearest
neighbour, so that a panel of small frames (the synthetic recipes' 64 x 128) is readable and its pixels stay
sharp."""

_MISSING_GREY = 96


def _titled(tile: np.ndarray, title: str) -> np.ndarray:
    """The tile under a white bar with its title, the font shrunk (down to half size) to fit the tile's width."""
    bar = np.full((TITLE_HEIGHT, tile.shape[1], 3), 255, dtype=np.uint8)
    scale = 0.4
    width = cv2.getTextSize(title, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0]
    scale *= max(min(1.0, (tile.shape[1] - 6) / max(width, 1)), 0.5)
    cv2.putText(bar, title, (3, TITLE_HEIGHT - 5), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([bar, tile])


def tile_images(tiles: Sequence[np.ndarray | None], titles: Sequence[str], columns: int) -> np.ndarray:
    """Lays out pictures on a grid, each resized (nearest) to the size of the first, enlarged to at least
    :data:`MIN_TILE_WIDTH`, and titled above.

    Args:
        tiles: ``(H, W, 3)`` uint8 pictures; None draws a grey "n/a" tile. The first must not be None.
        titles: one title per tile.
        columns: tiles per row; the last row is padded with white.

    Returns:
        ``(rows * (f H + TITLE_HEIGHT), columns * f W, 3)`` uint8, ``f = ceil(MIN_TILE_WIDTH / W)`` (at least 1).
    """
    if len(tiles) != len(titles) or not tiles or tiles[0] is None:
        raise ValueError("tile_images: expected as many titles as tiles and a first tile that is not None")
    factor = max(1, -(-MIN_TILE_WIDTH // tiles[0].shape[1]))
    h, w = factor * tiles[0].shape[0], factor * tiles[0].shape[1]
    cells = []
    for tile, title in zip(tiles, titles):
        if tile is None:
            tile = np.full((h, w, 3), _MISSING_GREY, dtype=np.uint8)
            cv2.putText(tile, "n/a", (w // 2 - 12, h // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
        elif tile.shape[:2] != (h, w):
            tile = cv2.resize(tile, (w, h), interpolation=cv2.INTER_NEAREST)
        cells.append(_titled(tile, title))
    blank = np.full_like(cells[0], 255)
    cells += [blank] * (-len(cells) % columns)
    rows = [np.concatenate(cells[i : i + columns], axis=1) for i in range(0, len(cells), columns)]
    return np.concatenate(rows, axis=0)


def _overlay(image: Tensor, labels: Tensor | None) -> np.ndarray | None:
    return None if labels is None else overlay_labels(image, labels)


def stage_panel(image: Tensor, seg_ego: Tensor | None, seg_object: Tensor | None, seg_fused: Tensor,
                update_gate: Tensor | None) -> np.ndarray:
    """The "effect of each stage" panel of one frame: five tiles in a row.

    Args:
        image: ``(3, H, W)`` input frame in ``[0, 1]``.
        seg_ego: ``(H, W)`` train ids decoded from the ego-compensated state ``s_ego``, or None.
        seg_object: ``(H, W)`` train ids decoded from the object-compensated state ``s_full``, or None.
        seg_fused: ``(H, W)`` train ids decoded from the fused state ``s_t`` (the filter's output).
        update_gate: ``(C, h, w)`` update gate ``u``, or None (shown as its channel mean, upsampled).

    Returns:
        ``(f H + TITLE_HEIGHT, 5 f W, 3)`` uint8, ``f`` the enlargement of :func:`tile_images`.
    """
    tiles = [to_uint8_image(image), _overlay(image, seg_ego), _overlay(image, seg_object),
             overlay_labels(image, seg_fused), None if update_gate is None else colorize_gate(update_gate)]
    titles = ["a) input", "b) ego-compensated", "c) object-compensated", "d) fused", "e) update gate"]
    return tile_images(tiles, titles, columns=5)


def comparison_panel(image: Tensor, seg_per_frame: Tensor | None, seg_filter: Tensor, depth: Tensor | None,
                     residual_flow: Tensor | None, update_gate: Tensor | None, *, filter_name: str = "MCDS-VSS",
                     max_flow: float | None = None) -> np.ndarray:
    """The main job's panel of one frame: input, per-frame and filter segmentations, depth, residual flow, gate.

    Args:
        image: ``(3, H, W)`` input frame in ``[0, 1]``.
        seg_per_frame: ``(H, W)`` train ids of the per-frame model, or None.
        seg_filter: ``(H, W)`` train ids of the filter.
        depth: ``(1, h, w)`` depth of the filter, metres, or None.
        residual_flow: ``(2, h, w)`` residual flow of the filter, pixels, or None.
        update_gate: ``(C, h, w)`` update gate, or None.
        filter_name: title of the filter's tile.
        max_flow: flow magnitude shown fully saturated (default: the largest in the frame).

    Returns:
        ``(2 (f H + TITLE_HEIGHT), 3 f W, 3)`` uint8, two rows of three tiles, ``f`` as in :func:`tile_images`.
    """
    tiles = [to_uint8_image(image), _overlay(image, seg_per_frame), overlay_labels(image, seg_filter),
             None if depth is None else colorize_depth(depth),
             None if residual_flow is None else colorize_flow(residual_flow, max_flow),
             None if update_gate is None else colorize_gate(update_gate)]
    titles = ["input", "per-frame", filter_name, "depth", "residual flow", "update gate"]
    return tile_images(tiles, titles, columns=3)
