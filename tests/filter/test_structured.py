"""The structured filter: first frame, identity motion, stage order, decoding flags, gradients per stage."""

from __future__ import annotations

import pytest
import torch
from tiny_recipes import REPO, tiny_recipe

from filterkit.errors import RecipeError
from filterkit.filter.build import build_filter
from filterkit.filter.state import INTERMEDIATES
from filterkit.geometry import backward_warp, resize_flow
from filterkit.recipe import load_recipe

R18 = REPO / "recipes/cityscapes/mcds_vss_r18.yaml"
H, W = 32, 64


@pytest.fixture(scope="module")
def recipe(tmp_path_factory):
    return tiny_recipe(R18, tmp_path_factory.mktemp("tiny"))


@pytest.fixture
def model(recipe):
    torch.manual_seed(0)
    return build_filter(recipe.model).eval()


def intrinsics(B: int = 2) -> torch.Tensor:
    return torch.tensor([[30.0, 0.0, W / 2 - 0.5], [0.0, 30.0, H / 2 - 0.5], [0.0, 0.0, 1.0]]).expand(B, 3, 3)


def frames(B: int = 2, T: int = 2) -> torch.Tensor:
    return torch.rand(B, T, 3, H, W, generator=torch.Generator().manual_seed(1))


@torch.no_grad()
def test_first_frame_is_segmented_directly_and_initialises_the_state(model):
    calls = []
    for step in model.predict_steps:
        step.register_forward_hook(lambda *a: calls.append(1))
    x = frames()[:, 0]
    out, state = model.init(x, intrinsics())
    h = model.encode(x)
    assert calls == []
    assert torch.equal(state.scene, h.h) and torch.equal(out.state, h.h)  # s_1 = h_1
    assert state.camera is None  # c_1 = 0
    assert torch.allclose(out.logits, model.decode_segmentation(h.h, h))
    assert all(getattr(out, name) is None
               for name in INTERMEDIATES | {"logits_propagated", "propagated_valid", "logits_ego"})
    model.step(x, intrinsics(), state)
    assert len(calls) == len(model.predict_steps) == 2


def identity_motion(model) -> None:
    """The ego-motion decoder's and the flow head's last convolutions at zero: ``T = I`` and ``Delta = 0``."""
    last = (model.pose_head.ego_motion_decoder.layers[-1], model.residual_flow_decoder.update_block.flow_head.conv2)
    for conv in last:
        conv.weight.zero_()
        conv.bias.zero_()


@torch.no_grad()
def test_identity_motion_and_zero_flow_predict_the_previous_state(model):
    identity_motion(model)
    x = frames()
    _, state = model.init(x[:, 0], intrinsics())
    out, _ = model.step(x[:, 1], intrinsics(), state)
    assert torch.equal(out.pose, torch.eye(4).expand(2, 4, 4))
    assert torch.equal(out.residual_flow, torch.zeros_like(out.residual_flow))
    inner = (..., slice(1, -1), slice(1, -1))
    assert torch.allclose(out.ego_warped[inner], state.scene[inner], atol=1e-5)
    assert torch.allclose(out.object_warped[inner], state.scene[inner], atol=1e-5)
    assert out.ego_valid[inner].min() == 1.0


@torch.no_grad()
def test_the_propagated_states_coverage_moves_the_ego_warps_along_the_residual_flow(model):
    """``propagated_valid``: the ego warp's coverage sampled where the residual flow points, times the flow warp's
    own. A sideways camera leaves the ego warp's holes on the left; a flow of 2 cells to the right moves them along
    and empties the last columns."""
    identity_motion(model)
    model.pose_head.ego_motion_decoder.layers[-1].bias.copy_(torch.tensor([30.0, 0, 0, 0, 0, 0]))
    model.residual_flow_decoder.update_block.flow_head.conv2.bias.copy_(torch.tensor([1.0, 0.0]))
    x = frames()
    _, state = model.init(x[:, 0], intrinsics())
    out, _ = model.step(x[:, 1], intrinsics(), state)
    flow = resize_flow(out.residual_flow, tuple(out.ego_valid.shape[-2:]))
    assert flow[:, 0].min() > 1.5 and out.ego_valid[..., 0].max() == 0 and out.ego_valid[..., -1].min() == 1
    torch.testing.assert_close(out.propagated_valid, backward_warp(out.ego_valid, flow)[0] * out.object_valid)
    # columns 3-4 hold the points the ego warp put at 5-6, which the ego warp's own coverage there would miss
    assert out.propagated_valid[..., 3:6].min() == 1 and out.ego_valid[..., 3:5].max() == 0
    assert out.propagated_valid[..., :3].max() == 0 and out.propagated_valid[..., -2:].max() == 0
    unpropagated, _ = model.step(x[:, 1], intrinsics(), state, decode_propagated=False)
    assert unpropagated.propagated_valid is None and unpropagated.logits_propagated is None


@torch.no_grad()
def test_decoding_the_propagated_state_in_training_leaves_the_running_statistics(model):
    """L_TC decodes the propagated state through the training decoder; its BatchNorm normalises that by the batch,
    but only the decoding of ``s_t`` (what inference decodes) moves the running statistics."""
    x, buffers = frames(), {}
    decoder = model.segmentation_decoder
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in decoder.modules())
    start = {k: v.clone() for k, v in decoder.state_dict().items()}
    model.train()
    for propagated in (False, True):
        decoder.load_state_dict(start)
        torch.manual_seed(0)  # the same dropout
        _, state = model.init(x[:, 0], intrinsics())
        out, _ = model.step(x[:, 1], intrinsics(), state, decode_propagated=propagated)
        buffers[propagated] = {k: v.clone() for k, v in decoder.state_dict().items()
                               if "running" in k or "tracked" in k}
    assert buffers[True] and all(torch.equal(buffers[True][k], buffers[False][k]) for k in buffers[True])
    assert any(not torch.equal(buffers[True][k], start[k]) for k in buffers[True])  # s_t's decoding moved them
    assert all(m.track_running_stats for m in decoder.modules() if isinstance(m, torch.nn.BatchNorm2d))
    # normalised by the batch's statistics, as in training
    batch_statistics = model.decode_segmentation(out.object_warped, out.features)
    torch.testing.assert_close(out.logits_propagated, batch_statistics)


@torch.no_grad()
def test_depth_of_the_ego_step_is_the_state_stride_level_only(tmp_path):
    tiny = tiny_recipe(R18, tmp_path)  # writes tmp_path/tiny_mcds_vss_r18.yaml
    state_stride = tmp_path / "state_stride.yaml"
    state_stride.write_text(f"extends: {tmp_path / 'tiny_mcds_vss_r18.yaml'}\n"
                            "model:\n  predict: [{name: ego, args: {depth_stride: null}}, {name: object}]\n")
    model = build_filter(load_recipe(state_stride).model).eval()
    assert tiny.model.predict[0].args.depth_stride == 1  # the recipes warp with the level stage 1 trains
    x = frames()
    _, state = model.init(x[:, 0], intrinsics())
    ran = []
    for block in model.depth_decoder.blocks:
        block.register_forward_hook(lambda *a: ran.append(1))
    out, _ = model.step(x[:, 1], intrinsics(), state)
    assert len(ran) == 2  # blocks 1-2 of 5: the stride-8 level, no full-resolution decoding
    assert out.depth.shape == (2, 1, H // 8, W // 8)
    # on the frame's grid, the state's depth upsampled in inverse depth, as the step's move warps frames with it
    upsampled = torch.nn.functional.interpolate(1 / out.depth, size=(H, W), mode="bilinear", align_corners=False)
    assert out.warp_depth.shape == (2, 1, H, W)
    torch.testing.assert_close(1 / out.warp_depth, upsampled, rtol=1e-5, atol=1e-6)
    full = model.estimate_depth(state.scene, state.features)
    assert sorted(full.disp) == [1, 2, 4, 8] and full.depth[1].shape == (2, 1, H, W)
    assert torch.allclose(full.depth[8], out.depth)
    # paper: 1/D = 1/D_min + (1/D_max - 1/D_min) sigma
    sigma = full.disp[8]
    assert torch.allclose(1 / full.depth[8], 1 / 0.1 + (1 / 100 - 1 / 0.1) * sigma, rtol=1e-4)


@torch.no_grad()
def test_the_ego_step_reports_the_full_resolution_depth_it_warped_with(model):
    x = frames()
    _, state = model.init(x[:, 0], intrinsics())
    out, _ = model.step(x[:, 1], intrinsics(), state)
    full = model.estimate_depth(state.scene, state.features, (1,)).depth[1]
    assert out.warp_depth.shape == (2, 1, H, W) and torch.equal(out.warp_depth, full)
    # the state grid's depth averages its inverse over each cell
    assert torch.allclose(1 / out.depth, torch.nn.functional.avg_pool2d(1 / full, 8), rtol=1e-5)


@torch.no_grad()
def test_decoding_flags(model):
    x = frames()
    first, state = model.init(x[:, 0], intrinsics())
    blind, blind_state = model.init(x[:, 0], intrinsics(), decode_segmentation=False)
    assert blind.logits is None and torch.equal(blind_state.scene, state.scene)
    out, after = model.step(x[:, 1], intrinsics(), state)
    blind, blind_after = model.step(x[:, 1], intrinsics(), state, decode_segmentation=False)
    assert blind.logits is None and blind.logits_propagated is not None
    assert torch.equal(blind_after.scene, after.scene) and torch.equal(blind.pose, out.pose)
    out, _ = model.step(x[:, 1], intrinsics(), state, decode_propagated=False)
    assert out.logits_propagated is None and out.logits_ego is None
    out, _ = model.step(x[:, 1], intrinsics(), state, decode_ego=True)
    assert torch.allclose(out.logits_propagated, model.decode_segmentation(out.object_warped, out.features))
    assert torch.allclose(out.logits_ego, model.decode_segmentation(out.ego_warped, out.features))


@torch.no_grad()
def test_camera_state_is_carried_between_steps(model):
    x = frames(T=3)
    _, state = model.init(x[:, 0], intrinsics())
    _, state = model.step(x[:, 1], intrinsics(), state)
    assert state.camera.shape == (2, 8, H // 8, W // 8)
    again = model.estimate_ego_motion(state.features, model.encode(x[:, 2]), state.camera)
    out, _ = model.step(x[:, 2], intrinsics(), state)
    assert torch.allclose(out.pose_vec, again.vec, atol=1e-6)
    zero = model.estimate_ego_motion(state.features, model.encode(x[:, 2]), torch.zeros_like(state.camera))
    assert torch.allclose(zero.vec, model.estimate_ego_motion(state.features, model.encode(x[:, 2])).vec)


def test_paper_modules_partition_the_parameters(model):
    owners = {}
    for name, module in model.paper_modules().items():
        for p in module.parameters():
            assert id(p) not in owners, f"parameter in {owners.get(id(p))} and {name}"
            owners[id(p)] = name
    assert set(owners) == {id(p) for p in model.parameters()}


def test_gradients_reach_exactly_the_trainable_modules_of_each_stage(recipe):
    torch.manual_seed(0)
    model = build_filter(recipe.model).train()
    modules = model.paper_modules()
    for stage in recipe.stages:
        model.zero_grad(set_to_none=True)
        for name, module in modules.items():
            module.requires_grad_(name in stage.trainable)
        outs = model(frames(T=3), intrinsics())
        loss = sum(o.logits.mean() for o in outs)
        loss = loss + sum(getattr(o, f).mean() for o in outs[1:]
                          for f in ("logits_propagated", "depth", "pose_vec", "residual_flow"))
        loss.backward()
        for name, module in modules.items():
            got = any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.parameters())
            assert got == (name in stage.trainable), (stage.name, name)


def test_bad_frames_are_reported(model):
    with pytest.raises(ValueError, match=r"^images of 28x64: the filter runs on frames whose height and width are "
                                         r"positive multiples of its stride 8, e.g. 24x64$"):
        model.encode(torch.rand(1, 3, 28, 64))
    with pytest.raises(ValueError, match=r"images: expected shape \(B, T, 3, H, W\)"):
        model(torch.rand(1, 3, H, W), intrinsics(1))


@torch.no_grad()
def test_skip_memory_blends_the_previous_filtered_skips_moved_by_the_predict_steps(model):
    identity_motion(model)  # so the moved skips are the previous ones inside the border
    model.skip_memory = 0.4
    seen = []
    model.segmentation_decoder.register_forward_pre_hook(lambda module, args: seen.append(args[1][0]))
    x, K = frames(), intrinsics()
    _, state = model.init(x[:, 0], K)
    skip0, skip1 = model.encode(x[:, 0]).skips[0], model.encode(x[:, 1]).skips[0]
    out, state = model.step(x[:, 1], K, state, decode_propagated=False)
    inner = (..., slice(2, -2), slice(2, -2))
    k1 = seen[-1]
    assert torch.equal(state.skips[0], k1)
    assert torch.allclose(k1[inner], (0.4 * skip0 + 0.6 * skip1)[inner], atol=1e-5)
    _, state = model.step(x[:, 1], K, state, decode_propagated=False)
    assert torch.allclose(seen[-1][inner], (0.4 * k1 + 0.6 * skip1)[inner], atol=1e-5)  # k_1 is remembered


def test_skip_memory_is_a_share_below_one_and_needs_predict_steps(recipe, tmp_path):
    per_frame = build_filter(recipe.model.model_copy(update={"predict": [], "skip_memory": 0.5}))
    assert per_frame.skip_memory == 0.0  # nothing to move the skips with
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"extends: {R18}\nmodel: {{skip_memory: 1.0}}\n")
    with pytest.raises(RecipeError, match="model.skip_memory"):
        load_recipe(bad)
