"""Edge-aware smoothness (L_Reg, eq. 4) against hand-computed values."""

import math

import pytest
import torch

from filterkit.losses import edge_aware_smoothness


def test_edge_aware_smoothness_hand_value():
    disp = torch.tensor([[1.0, 2.0, 3.0], [1.0, 2.0, 5.0]], dtype=torch.float64).view(1, 1, 2, 3)
    image = torch.zeros(1, 3, 2, 3, dtype=torch.float64)
    image[..., 2] = 0.6  # a vertical edge between columns 1 and 2, in every channel
    mean = 14 / 6
    dx = [1 / mean, 1 / mean * math.exp(-0.6), 1 / mean, 3 / mean * math.exp(-0.6)]
    dy = [0.0, 0.0, 2 / mean]
    expected = sum(dx) / 4 + sum(dy) / 3
    assert edge_aware_smoothness(disp, image).item() == pytest.approx(expected, rel=1e-6)  # the 1e-7 guard on the mean


def test_edge_aware_smoothness_averages_the_image_gradient_over_channels():
    disp = torch.tensor([[[[1.0, 3.0]]]], dtype=torch.float64).expand(1, 1, 2, 2)
    image = torch.zeros(1, 3, 2, 2, dtype=torch.float64)
    image[0, 0, :, 1] = 0.9  # only the red channel has an edge: mean gradient 0.3
    assert edge_aware_smoothness(disp, image).item() == pytest.approx(math.exp(-0.3), rel=1e-6)


def test_edge_aware_smoothness_is_blind_to_the_disparity_scale_and_zero_when_flat():
    disp, image = torch.rand(2, 1, 6, 7) + 0.1, torch.rand(2, 3, 6, 7)
    torch.testing.assert_close(edge_aware_smoothness(5 * disp, image), edge_aware_smoothness(disp, image))
    assert edge_aware_smoothness(torch.full((2, 1, 6, 7), 0.3), image) == 0


def test_edge_aware_smoothness_checks_shapes():
    with pytest.raises(ValueError, match=r"^size must agree: disp=\(6, 7\), image=\(6, 8\)"):
        edge_aware_smoothness(torch.rand(1, 1, 6, 7), torch.rand(1, 3, 6, 8))
