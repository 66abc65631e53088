"""Panels: layout, sizes and the tiles of missing stages."""

import numpy as np
import pytest
import torch

from filterkit.viz import comparison_panel, stage_panel, tile_images
from filterkit.viz.panels import MIN_TILE_WIDTH, TITLE_HEIGHT

H, W = 16, 24
F = -(-MIN_TILE_WIDTH // W)  # the enlargement of tiles this small


def test_stage_panel_has_five_titled_tiles_of_the_enlarged_input():
    image = torch.rand(3, H, W)
    seg = torch.randint(0, 19, (H, W))
    panel = stage_panel(image, seg, seg, seg, torch.rand(8, H // 4, W // 4))
    assert panel.shape == (F * H + TITLE_HEIGHT, 5 * F * W, 3) and panel.dtype == np.uint8
    pixels = (image.permute(1, 2, 0) * 255).round().byte().numpy()
    assert (panel[TITLE_HEIGHT:, : F * W] == pixels.repeat(F, 0).repeat(F, 1)).all()  # each pixel an F x F block


def test_missing_stages_are_grey_tiles():
    image = torch.zeros(3, H, W)
    panel = stage_panel(image, None, None, torch.zeros(H, W, dtype=torch.long), None)
    ego_tile = panel[TITLE_HEIGHT:, F * W : 2 * F * W]
    assert np.median(ego_tile) == 96  # grey, with a small "n/a" label


def test_gate_tile_is_upsampled_nearest():
    gate = torch.zeros(1, 2, 2)
    gate[0, 0, 0] = 1.0
    panel = stage_panel(torch.zeros(3, H, W), None, None, torch.zeros(H, W, dtype=torch.long), gate)
    tile = panel[TITLE_HEIGHT:, 4 * F * W :, 0]
    assert (tile[: F * H // 2, : F * W // 2] == 255).all() and (tile[F * H // 2 :, :] == 0).all()


def test_comparison_panel_is_two_rows_of_three():
    image = torch.rand(3, H, W)
    seg = torch.randint(0, 19, (H, W))
    panel = comparison_panel(image, seg, seg, torch.rand(1, H // 2, W // 2) + 1, torch.randn(2, H // 2, W // 2),
                             torch.rand(4, H // 2, W // 2))
    assert panel.shape == (2 * (F * H + TITLE_HEIGHT), 3 * F * W, 3)


def test_tile_images_pads_the_last_row_and_checks_titles():
    tile = np.zeros((4, MIN_TILE_WIDTH, 3), dtype=np.uint8)  # wide enough to keep its size
    assert tile_images([tile] * 4, ["a", "b", "c", "d"], columns=3).shape == (2 * (4 + TITLE_HEIGHT),
                                                                              3 * MIN_TILE_WIDTH, 3)
    with pytest.raises(ValueError, match="as many titles"):
        tile_images([tile], [], columns=1)
