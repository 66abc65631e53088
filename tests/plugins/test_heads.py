"""Segmentation, depth and pose heads: shapes from the declared features, the paper's sizes, their invariants."""

from __future__ import annotations

import pytest
import torch

from filterkit.filter.interfaces import FeatureInfo
from filterkit.filter.state import Features
from filterkit.geometry import disp_to_depth
from filterkit.registry import build

INFO = FeatureInfo(channels=16, stride=8, skip_channels=(6,), skip_strides=(4,))


def test_deeplabv3plus_decoder_fuses_the_skip_at_stride_4():
    head = build("seg_heads", "deeplabv3plus", {"low_level_channels": 4, "channels": 8}, feature_info=INFO,
                 num_classes=5)
    logits = head(torch.rand(2, 16, 4, 8), (torch.rand(2, 6, 8, 16),))
    assert logits.shape == (2, 5, 8, 16)
    with pytest.raises(ValueError, match="needs a low-level skip"):
        build("seg_heads", "deeplabv3plus", {}, feature_info=FeatureInfo(16, 8), num_classes=5)


def test_hrnetv2_head_is_two_1x1_convolutions_of_the_paper_size():
    head = build("seg_heads", "hrnetv2", {}, feature_info=FeatureInfo(270, 4), num_classes=19)
    assert sum(p.numel() for p in head.parameters()) == 270 * 270 + 2 * 270 + 270 * 19 + 19  # 78.6K (paper 78.8K)
    assert head(torch.rand(1, 270, 3, 5), ()).shape == (1, 19, 3, 5)


def test_depth_decoder_levels_follow_the_state_stride():
    depth = build("depth_heads", "mcds_vss", {"channels": [8, 8, 4, 4, 4]}, feature_info=INFO)
    assert depth.strides == (8, 4, 2, 1)
    disp = depth(torch.rand(2, 16, 4, 8), depth.strides)
    assert {s: tuple(d.shape) for s, d in disp.items()} == {8: (2, 1, 4, 8), 4: (2, 1, 8, 16), 2: (2, 1, 16, 32),
                                                           1: (2, 1, 32, 64)}
    assert all(0 <= d.min() and d.max() <= 1 for d in disp.values())
    hr = build("depth_heads", "mcds_vss", {"channels": [8, 8, 4, 4, 4]}, feature_info=FeatureInfo(16, 4))
    assert hr.strides == (4, 2, 1)
    with pytest.raises(ValueError, match=r"strides must be a non-empty subset of \(4, 2, 1\), got \(8,\)"):
        hr(torch.rand(1, 16, 4, 4), (8,))
    with pytest.raises(ValueError, match="power of two"):
        build("depth_heads", "mcds_vss", {}, feature_info=FeatureInfo(16, 6))


def test_far_depths_keep_their_values_and_gradients_under_bfloat16_autocast():
    depth = build("depth_heads", "mcds_vss", {"channels": [8, 8, 4, 4, 4]}, feature_info=INFO)
    scene = torch.rand(1, 16, 4, 8)
    conv = depth.disp_convs["8"][1]
    with torch.no_grad():  # logits from 5 to 7: depths of 13-52 m, where a bfloat16 sigmoid has two values
        conv.weight.zero_()
        conv.bias.fill_(6.0)
        conv.weight[0, 0, 1, 1] = 2.0
    exact = disp_to_depth(depth(scene - 0.5, (8,))[8], 0.1, 100.0)
    logits = (scene - 0.5).requires_grad_()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        depth16 = disp_to_depth(depth(logits, (8,))[8], 0.1, 100.0)
    assert depth16.dtype == torch.float32
    torch.testing.assert_close(depth16, exact, rtol=0.02, atol=0.0)
    depth16.sum().backward()
    assert (logits.grad[:, 0].abs() > 0).all()


def test_depth_decoder_runs_only_the_blocks_a_stride_needs():
    depth = build("depth_heads", "mcds_vss", {"channels": [8, 8, 4, 4, 4]}, feature_info=INFO)
    ran = []
    for i, block in enumerate(depth.blocks):
        block.register_forward_hook(lambda *a, i=i: ran.append(i))
    coarse = depth(torch.rand(1, 16, 4, 8), (8,))
    assert ran == [0, 1] and list(coarse) == [8]
    ran.clear()
    fine = depth(torch.rand(1, 16, 4, 8), (1,))
    assert ran == [0, 1, 2, 3, 4] and list(fine) == [1]


def test_depth_decoder_with_skips_reads_the_frame_skip_after_upsampling():
    torch.manual_seed(0)
    depth = build("depth_heads", "mcds_vss", {"channels": [8, 8, 4, 4, 4], "skips": True}, feature_info=INFO)
    assert depth.block_skips == [None, None, 0, None, None]  # INFO's one skip: stride 4, after block 3's upsampling
    scene, skip = torch.rand(2, 16, 4, 8), torch.rand(2, 6, 8, 16)
    disp = depth(scene, (1,), (skip,))[1]
    assert disp.shape == (2, 1, 32, 64)
    assert not torch.allclose(disp, depth(scene, (1,), (torch.rand(2, 6, 8, 16),))[1])
    assert torch.allclose(depth(scene, (8,), ())[8], depth(scene, (8,), (skip,))[8])  # stride 8: before the skip
    with pytest.raises(ValueError, match="Features.skips"):
        depth(scene, (1,), ())
    with pytest.raises(ValueError, match="no skip at the decoder's strides"):
        build("depth_heads", "mcds_vss", {"skips": True}, feature_info=FeatureInfo(16, 8))


def test_depth_decoder_with_skips_at_two_strides_reads_each_after_its_upsampling():
    info = FeatureInfo(16, 8, skip_channels=(6, 3), skip_strides=(4, 2))
    depth = build("depth_heads", "mcds_vss", {"channels": [8, 8, 4, 4, 4], "skips": True}, feature_info=info)
    assert depth.block_skips == [None, None, 0, 1, None]
    scene, skips = torch.rand(2, 16, 4, 8), (torch.rand(2, 6, 8, 16), torch.rand(2, 3, 16, 32))
    assert depth(scene, (1,), skips)[1].shape == (2, 1, 32, 64)
    assert not torch.allclose(depth(scene, (1,), skips)[1], depth(scene, (1,), (skips[0], torch.rand(2, 3, 16, 32)))[1])


def pose_head(**args):
    args = {"motion_channels": [8, 8, 4], "camera_channels": 6, "decoder_channels": [6, 6, 4, 4], **args}
    return build("pose_heads", "mcds_vss", args, feature_info=INFO)


def test_pose_head_starts_near_identity_and_carries_a_camera_state():
    torch.manual_seed(0)
    head = pose_head()
    F0, F1 = Features(torch.rand(2, 16, 5, 7)), Features(torch.rand(2, 16, 5, 7))
    vec, camera = head(F0, F1, None)
    assert vec.shape == (2, 6) and camera.shape == (2, 6, 5, 7)
    assert torch.allclose(head(F0, F1, torch.zeros_like(camera))[0], vec)  # None is the zero state c_1
    unscaled = pose_head(output_scale=1.0)
    unscaled.load_state_dict(head.state_dict())
    assert torch.allclose(unscaled(F0, F1, None)[0] * 0.01, vec, atol=1e-7)  # the 0.01 output scale
    assert not torch.allclose(head(F0, F1, camera)[0], vec)  # the previous camera state is used


def test_pose_head_normalises_its_inputs():
    torch.manual_seed(0)
    head = pose_head().train()
    h0, h1 = torch.rand(4, 16, 5, 7), torch.rand(4, 16, 5, 7)
    vec, _ = head(Features(h0), Features(h1), None)
    vec_scaled, _ = head(Features(100 * h0 - 3), Features(100 * h1 - 3), None)  # batch norm of the inputs: scale and offset free
    assert torch.allclose(vec, vec_scaled, atol=1e-5)


def test_pose_head_of_the_paper_has_the_paper_sizes():
    head = build("pose_heads", "mcds_vss", {}, feature_info=FeatureInfo(256, 8))
    sizes = {name: sum(p.numel() for p in getattr(head, name).parameters()) / 1e6
             for name in ("motion_encoder", "motion_update", "ego_motion_decoder")}
    for name, paper in {"motion_encoder": 4.8, "motion_update": 2.8, "ego_motion_decoder": 1.6}.items():
        assert 0.8 < sizes[name] / paper < 1.2, (name, sizes[name])


def test_pixel_pose_head_reads_the_frames_and_carries_a_camera_state():
    torch.manual_seed(0)
    head = build("pose_heads", "pixels", {"channels": [8, 8, 8], "camera_channels": 6}, feature_info=INFO).train()
    x0, x1 = torch.rand(4, 3, 32, 48), torch.rand(4, 3, 32, 48)
    F0, F1 = Features(torch.rand(4, 16, 4, 6), image=x0), Features(torch.rand(4, 16, 4, 6), image=x1)
    vec, camera = head(F0, F1, None)
    assert vec.shape == (4, 6) and camera.shape == (4, 6, 4, 6)  # three halvings: the camera state at H/8
    assert vec.abs().max() < 0.05  # output scale 0.01: training starts near the identity motion
    assert not torch.allclose(head(F0, F1, camera)[0], vec)  # the previous camera state is used
    other_h = head(Features(torch.rand(4, 16, 4, 6), image=x0), Features(torch.rand(4, 16, 4, 6), image=x1), None)
    assert torch.allclose(other_h[0], vec)  # pixels only: the features do not matter
    scaled = head(Features(F0.h, image=3 * x0 + 1), Features(F1.h, image=3 * x1 + 1), None)
    assert torch.allclose(scaled[0], vec, atol=1e-6)  # batch norm of the inputs: scale and offset free
    with pytest.raises(ValueError, match="Features.image"):
        head(Features(F0.h), Features(F1.h), None)


@pytest.mark.parametrize("name, args", [
    ("pixels", {"channels": [8, 8, 8], "camera_channels": 6}),
    ("mcds_vss", {"motion_channels": [8, 8, 4], "camera_channels": 6, "decoder_channels": [6, 6, 4, 4]}),
])
def test_pose_head_of_a_vehicle_moves_along_the_chord_of_its_turn(name, args):
    torch.manual_seed(0)
    head = build("pose_heads", name, {**args, "output_scale": 1.0, "motion": "vehicle"}, feature_info=INFO).train()
    decoder = head.ego_motion_decoder
    last = [m for m in decoder.modules() if isinstance(m, torch.nn.Conv2d)][-1]
    assert last.out_channels == 5  # tx is not predicted
    F0, F1 = (Features(torch.rand(4, 16, 4, 6), image=torch.rand(4, 3, 32, 48)) for _ in range(2))
    vec, _ = head(F0, F1, None)
    assert vec.shape == (4, 6) and vec[:, 4].abs().min() > 1e-4  # turning
    torch.testing.assert_close(vec[:, 0], vec[:, 2] * (vec[:, 4] / 2).tan())
    vec[:, 0].sum().backward()  # the sideways motion teaches the length and the yaw, nothing else
    grad = last.weight.grad.abs().sum(dim=(1, 2, 3))
    assert grad[[1, 3]].min() > 0 and grad[[0, 2, 4]].max() == 0  # of [ty, tz, rx, ry, rz]: tz and ry
