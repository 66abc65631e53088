"""Colours of labels, depth, flow and the update gate."""

import numpy as np
import pytest
import torch

from filterkit.data.labels import PALETTE
from filterkit.viz import colorize_depth, colorize_flow, colorize_gate, colorize_labels, overlay_labels, to_uint8_image


def test_labels_take_the_cityscapes_colours_and_ignored_pixels_are_black():
    rgb = colorize_labels(torch.tensor([[0, 13], [18, 255]]))
    assert rgb.dtype == np.uint8 and rgb.shape == (2, 2, 3)
    assert rgb.reshape(-1, 3).tolist() == [list(PALETTE[0]), list(PALETTE[13]), list(PALETTE[18]), [0, 0, 0]]


def test_overlay_blends_labelled_pixels_only():
    image = torch.full((3, 1, 2), 0.2)  # 51 in uint8
    out = overlay_labels(image, torch.tensor([[13, 255]]), alpha=0.5)
    assert out[0, 0].tolist() == [round(0.5 * 0 + 0.5 * 51), round(0.5 * 0 + 0.5 * 51), round(0.5 * 142 + 0.5 * 51)]
    assert out[0, 1].tolist() == [51, 51, 51]
    with pytest.raises(ValueError, match="share H and W"):
        overlay_labels(image, torch.zeros(2, 2, dtype=torch.long))


def test_to_uint8_image_rounds_and_clamps():
    image = torch.tensor([0.0, 0.5, 2.0]).view(3, 1, 1)
    assert to_uint8_image(image)[0, 0].tolist() == [0, 128, 255]


def test_depth_near_is_bright_and_the_far_end_is_clipped_at_the_95th_percentile():
    depth = torch.linspace(1.0, 100.0, 100).view(1, 10, 10)
    rgb = colorize_depth(depth).astype(int)
    assert rgb.shape == (10, 10, 3)
    brightness = rgb.sum(-1).reshape(-1)
    assert brightness[0] > brightness[50] > brightness[-1]  # 1 m brighter than 51 m brighter than 100 m
    assert (rgb.reshape(-1, 3)[:5] == rgb.reshape(-1, 3)[0]).all()  # the 5 nearest saturate together


def test_flow_colour_wheel():
    flow = torch.zeros(2, 1, 4)
    flow[0, 0, 1] = -2.0  # left, full magnitude
    flow[1, 0, 2] = -1.0  # up, half magnitude
    flow[0, 0, 3] = 4.0  # right, over the chosen maximum
    rgb = colorize_flow(flow, max_magnitude=2.0)
    assert rgb[0, 0].tolist() == [255, 255, 255]  # no motion is white
    assert rgb[0, 1].tolist() == [0, round(255 * (1 - 2 / 11)), 255]  # 27th of 55 hues: cyan-blue, step 2
    hue_up = np.array([4.5 / 13, 0.0, 1.0])  # between blue-magenta steps 4 and 5
    assert rgb[0, 2].tolist() == np.round(255 * (1 - 0.5 * (1 - hue_up))).astype(int).tolist()
    assert rgb[0, 3].tolist() == [round(0.75 * 255), 0, 0]  # red, darkened beyond the maximum


def test_gate_is_the_channel_mean_in_grey():
    gate = torch.stack([torch.full((2, 3), 0.2), torch.full((2, 3), 0.6)])
    rgb = colorize_gate(gate)
    assert rgb.shape == (2, 3, 3) and (rgb == round(0.4 * 255)).all()


def test_wrong_shapes_are_reported():
    with pytest.raises(ValueError, match="flow: expected shape"):
        colorize_flow(torch.zeros(3, 2, 2))
    with pytest.raises(ValueError, match="depth: expected shape"):
        colorize_depth(torch.ones(2, 2, 2))
    with pytest.raises(ValueError, match="labels: expected shape"):
        colorize_labels(torch.zeros(1, 2, 2))
