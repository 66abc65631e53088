"""Residual flow decoders: lite RAFT on feature grids, the distiller; shapes, strides, the pyramid limit."""

from __future__ import annotations

import pytest
import torch

from filterkit.filter.interfaces import FeatureInfo
from filterkit.registry import build

SMALL = {"feature_channels": 8, "hidden_channels": 8, "context_channels": 8, "iterations": 3}


def test_lite_raft_works_on_the_state_grid():
    torch.manual_seed(0)
    raft = build("flow_heads", "lite_raft", {**SMALL, "corr_levels": 3}, feature_info=FeatureInfo(12, 8))
    s, h = torch.rand(2, 12, 8, 12), torch.rand(2, 12, 8, 12)
    flow = raft(s, h)
    assert flow.shape == (2, 2, 8, 12) and torch.isfinite(flow).all()
    flow.abs().mean().backward()
    assert raft.feature_encoder.weight.grad.abs().sum() > 0 and raft.context_encoder.weight.grad.abs().sum() > 0


def test_lite_raft_refines_from_zero():
    raft = build("flow_heads", "lite_raft", {**SMALL, "corr_levels": 2}, feature_info=FeatureInfo(12, 8))
    head = raft.update_block.flow_head.conv2
    torch.nn.init.zeros_(head.weight)
    torch.nn.init.zeros_(head.bias)
    assert torch.equal(raft(torch.rand(1, 12, 8, 8), torch.rand(1, 12, 8, 8)), torch.zeros(1, 2, 8, 8))
    torch.nn.init.constant_(head.bias, 0.25)  # every iteration adds Delta F = 0.25 px: F^{k+1} = F^k + Delta F^k
    assert torch.allclose(raft(torch.rand(1, 12, 8, 8), torch.rand(1, 12, 8, 8)), torch.full((1, 2, 8, 8), 0.75))


def test_lite_raft_at_a_coarser_flow_stride_returns_the_state_grid():
    raft = build("flow_heads", "lite_raft", {**SMALL, "corr_levels": 2, "flow_stride": 8},
                 feature_info=FeatureInfo(12, 4))
    head = raft.update_block.flow_head.conv2
    torch.nn.init.zeros_(head.weight)
    torch.nn.init.constant_(head.bias, 0.5)
    flow = raft(torch.rand(1, 12, 16, 24), torch.rand(1, 12, 16, 24))
    # 3 x 0.5 px at stride 8 is 3 px at stride 4
    assert flow.shape == (1, 2, 16, 24) and torch.allclose(flow, torch.full_like(flow, 3.0))
    with pytest.raises(ValueError, match="flow_stride 6 must be a multiple"):
        build("flow_heads", "lite_raft", {"flow_stride": 6}, feature_info=FeatureInfo(12, 4))


def test_every_pyramid_level_keeps_two_pixels():
    raft = build("flow_heads", "lite_raft", {**SMALL, "corr_levels": 4}, feature_info=FeatureInfo(12, 8))
    with pytest.raises(ValueError, match=r"a 12x24 grid is too small for corr_levels=4 .* >= 16 px"):
        raft(torch.rand(1, 12, 12, 24), torch.rand(1, 12, 12, 24))
    assert torch.isfinite(raft(torch.rand(1, 12, 16, 16), torch.rand(1, 12, 16, 16))).all()


def test_distiller_predicts_no_motion_before_training():
    distiller = build("flow_heads", "distiller", {"channels": [8, 12]}, feature_info=FeatureInfo(12, 8))
    flow = distiller(torch.rand(2, 12, 7, 9), torch.rand(2, 12, 7, 9))
    assert torch.equal(flow, torch.zeros(2, 2, 7, 9))
    flow.sum().backward()
    assert distiller.flow.weight.grad.abs().sum() > 0
