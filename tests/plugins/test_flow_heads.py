"""Residual flow decoders: lite RAFT on feature grids, RAFT-small on pixels, the distiller; shapes, strides, the
pyramid limit."""

from __future__ import annotations

import pickle

import pytest
import torch

from filterkit.errors import FrameSizeError, RecipeError
from filterkit.filter.interfaces import FeatureInfo
from filterkit.recipe import load_recipe
from filterkit.registry import build, get
from tests.filter.tiny_recipes import REPO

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
    shared = raft.corr_block.corr_pyramid
    flow = raft(torch.rand(1, 12, 16, 24), torch.rand(1, 12, 16, 24))
    # 3 x 0.5 px at stride 8 is 3 px at stride 4
    assert flow.shape == (1, 2, 16, 24) and torch.allclose(flow, torch.full_like(flow, 3.0))
    assert raft(torch.rand(1, 12, 17, 33), torch.rand(1, 12, 17, 33)).shape == (1, 2, 17, 33)  # an odd grid
    # the shared block is never written: nothing is held between calls, and two threads running one model do not
    # overwrite each other's pyramid
    assert raft.corr_block.corr_pyramid is shared
    with pytest.raises(ValueError, match="flow_stride 6 must be a multiple"):
        build("flow_heads", "lite_raft", {"flow_stride": 6}, feature_info=FeatureInfo(12, 4))


def test_every_pyramid_level_keeps_two_pixels():
    raft = build("flow_heads", "lite_raft", {**SMALL, "corr_levels": 4}, feature_info=FeatureInfo(12, 8))
    with pytest.raises(FrameSizeError, match=r"a 12x24 grid is too small for corr_levels=4 .* >= 16 px"):
        raft(torch.rand(1, 12, 12, 24), torch.rand(1, 12, 12, 24))
    assert torch.isfinite(raft(torch.rand(1, 12, 16, 16), torch.rand(1, 12, 16, 16))).all()


def test_pixel_raft_reads_frames_and_estimates_on_rafts_grid():
    torch.manual_seed(0)
    raft = build("flow_heads", "pixels", {**SMALL, "encoder_channels": [4, 4, 8, 8], "corr_levels": 2},
                 feature_info=FeatureInfo(12, 8))
    assert raft.reads_pixels and not build("flow_heads", "lite_raft", SMALL, feature_info=FeatureInfo(12, 8)).reads_pixels
    flow = raft(torch.rand(2, 3, 64, 96), torch.rand(2, 3, 64, 96))
    assert flow.shape == (2, 2, 8, 12) and torch.isfinite(flow).all()
    flow.abs().mean().backward()
    for encoder in (raft.feature_encoder, raft.context_encoder):
        assert encoder.convnormrelu[0].weight.grad.abs().sum() > 0 and encoder.conv.weight.grad.abs().sum() > 0
    head = raft.update_block.flow_head.conv2
    torch.nn.init.zeros_(head.weight)
    torch.nn.init.constant_(head.bias, -0.5)  # 3 iterations of Delta F = -0.5 px of the stride-8 grid
    assert torch.allclose(raft(torch.rand(1, 3, 32, 32), torch.rand(1, 3, 32, 32)), torch.full((1, 2, 4, 4), -1.5))
    with pytest.raises(ValueError, match=r"expected two frames \(B, 3, H, W\) of one shape, got source \(1, 12, 8, 8\)"):
        raft(torch.rand(1, 12, 8, 8), torch.rand(1, 12, 8, 8))


@pytest.mark.parametrize(("stride", "channels"), [(8, [4, 4, 8, 12]), (4, [4, 4, 8, 8])])
def test_pixel_raft_estimates_at_its_own_stride_whatever_the_state_stride(stride, channels):
    raft = build("flow_heads", "pixels", {**SMALL, "stride": stride, "encoder_channels": channels, "corr_levels": 2},
                 feature_info=FeatureInfo(12, 4))
    assert raft(torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 96)).shape == (1, 2, 64 // stride, 96 // stride)


def test_pixel_raft_stages_of_stride_one_keep_their_channels():
    with pytest.raises(ValueError, match=r"stage 3 has stride 1 at stride 4 and must keep the 8 channels before it, "
                                          r"got 12"):
        build("flow_heads", "pixels", {"stride": 4, "encoder_channels": [4, 4, 8, 12]}, feature_info=FeatureInfo(12, 4))
    with pytest.raises(ValueError, match=r"stage 1 has stride 1 at stride 8 and must keep the 4 channels"):
        build("flow_heads", "pixels", {"encoder_channels": [4, 8, 8, 8]}, feature_info=FeatureInfo(12, 8))


def shifted_texture(shift: int, H: int = 64, W: int = 96) -> tuple[torch.Tensor, torch.Tensor]:
    """``(source, target)`` with ``target(p) = source(p + shift)`` along x: the flow is ``shift`` px everywhere."""
    noise = torch.rand(1, 3, H // 4, W // 4, generator=torch.Generator().manual_seed(0))
    target = torch.nn.functional.interpolate(noise, size=(H, W), mode="bicubic", align_corners=False).clamp(0, 1)
    return torch.roll(target, shifts=shift, dims=-1), target


def test_pixel_raft_starts_from_its_initial_flow_and_learns_a_correction():
    torch.manual_seed(0)
    args = {**SMALL, "stride": 4, "encoder_channels": [4, 4, 8, 8], "corr_levels": 2,
            "initial_flow": {"name": "opencv_dis", "args": {"finest_scale": 0}}}
    raft = build("flow_heads", "pixels", args, feature_info=FeatureInfo(12, 8))
    source, target = shifted_texture(4)
    flow = raft(source, target)  # untrained: Delta F = 0, so F = F^0, DIS's 4 px pooled to 1 px of the stride-4 grid
    inner = flow[0, :, 3:-3, 3:-3]
    assert flow.shape == (1, 2, 16, 24)
    assert torch.allclose(inner[0], torch.tensor(1.0), atol=0.1) and inner[1].abs().max() < 0.1
    flow.sum().backward()  # the flow head's last layer is zero but learns; the layers before it wait for it
    assert raft.update_block.flow_head.conv2.weight.grad.abs().sum() > 0
    assert raft.feature_encoder.convnormrelu[0].weight.grad.abs().sum() == 0
    torch.nn.init.constant_(raft.update_block.flow_head.conv2.bias, 0.25)  # F^0 + 3 x 0.25 px
    assert torch.allclose(raft(source, target)[0, :, 3:-3, 3:-3], inner + torch.tensor([0.75, 0.75])[:, None, None],
                          atol=1e-5)
    zero_start = build("flow_heads", "pixels", {k: v for k, v in args.items() if k != "initial_flow"},
                       feature_info=FeatureInfo(12, 8))
    assert zero_start.initial_flow is None and zero_start.update_block.flow_head.conv2.weight.abs().sum() > 0
    odd = (source[..., :62, :94], target[..., :62, :94])  # not multiples of the stride 4: the grid rounds up
    assert raft(*odd).shape == (1, 2, 16, 24)


def test_a_nested_component_pickles_as_the_arguments_of_a_plugin_in_a_spawned_worker_would():
    args = get("flow_heads", "pixels").Args.model_validate({"initial_flow": {"name": "opencv_dis",
                                                                             "args": {"finest_scale": 0}}})
    assert pickle.loads(pickle.dumps(args)) == args


def test_pixel_raft_initial_flow_needs_only_the_frames():
    with pytest.raises(ValueError, match="initial_flow 'ground_truth' reads the clip's ground truth"):
        build("flow_heads", "pixels", {"initial_flow": {"name": "ground_truth"}}, feature_info=FeatureInfo(12, 8))


@pytest.mark.parametrize(("initial_flow", "message"), [
    ("{name: opencv_dis, args: {patch_sise: 12}}", "initial_flow: args.patch_sise: extra inputs are not permitted"),
    ("{name: opencv_diss}", "initial_flow: no 'filterkit.flow_teachers' plugin named 'opencv_diss'; did you mean "
                            "'opencv_dis'?"),
])
def test_pixel_raft_initial_flow_is_checked_with_the_recipe_at_its_line(tmp_path, initial_flow, message):
    recipe = tmp_path / "r.yaml"
    recipe.write_text(f"extends: {REPO / 'recipes/synthetic/mcds_vss.yaml'}\n"
                      f"model:\n  flow_head:\n    name: pixels\n    args:\n      initial_flow: {initial_flow}\n")
    with pytest.raises(RecipeError) as caught:
        load_recipe(recipe)
    assert str(caught.value) == f"{recipe}:6: model.flow_head.args.{message}" + (" Registered: ground_truth, "
                                                                               "opencv_dis, raft" if "diss" in
                                                                               initial_flow else "")


def test_distiller_predicts_no_motion_before_training():
    distiller = build("flow_heads", "distiller", {"channels": [8, 12]}, feature_info=FeatureInfo(12, 8))
    flow = distiller(torch.rand(2, 12, 7, 9), torch.rand(2, 12, 7, 9))
    assert torch.equal(flow, torch.zeros(2, 2, 7, 9))
    flow.sum().backward()
    assert distiller.flow.weight.grad.abs().sum() > 0
