"""Colours of labels, depth, flow and the update gate."""

import numpy as np
import pytest
import torch

from filterkit.data.labels import PALETTE
from filterkit.viz import colorize_depth, colorize_flow, colorize_gate, colorize_labels, overlay_labels, to_uint8_image
from filterkit.viz.colorize import apply_colormap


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


def test_ids_of_no_class_are_not_coloured_and_alpha_is_an_opacity():
    labels = torch.tensor([[-1, 0, 19, 300]])
    assert colorize_labels(labels).tolist() == [[[0, 0, 0], list(PALETTE[0]), [0, 0, 0], [0, 0, 0]]]
    image = torch.full((3, 1, 4), 0.4)
    assert overlay_labels(image, labels)[0, [0, 2, 3]].tolist() == [[102, 102, 102]] * 3  # the image shows
    with pytest.raises(ValueError, match=r"alpha: expected an opacity in \[0, 1\], got 1.5"):
        overlay_labels(image, labels, alpha=1.5)


def test_pixels_without_a_finite_value_are_black_and_leave_the_others_as_they_were():
    depth = torch.linspace(2.0, 40.0, 12).view(3, 4)
    holed = depth.clone()
    holed[0, 0] = float("nan")
    with_hole = colorize_depth(holed[None])
    assert with_hole[0, 0].tolist() == [0, 0, 0]
    nearest, farthest = apply_colormap(np.array([[1.0, 0.0]]), "magma", 0.0, 1.0)[0]
    assert with_hole[0, 1].tolist() == nearest.tolist() and with_hole[2, 3].tolist() == farthest.tolist()
    flow = torch.zeros(2, 2, 3)
    flow[0, 0, 1] = 2.0
    broken = flow.clone()
    broken[:, 1, 2] = torch.tensor([float("nan"), float("inf")])
    broken[0, 1, 0] = float("inf")
    assert colorize_flow(broken)[1, [0, 2]].tolist() == [[0, 0, 0]] * 2
    assert np.array_equal(colorize_flow(broken)[0], colorize_flow(flow)[0])  # the scale of the finite flow
    assert colorize_depth(torch.full((1, 2, 2), float("nan"))).max() == 0
