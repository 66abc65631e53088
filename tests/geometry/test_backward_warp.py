"""backward_warp (bilinear and nearest, for features and label maps), rigid_flow and flow_into_warped."""

import pytest
import torch
from geometry_scenes import pinhole, translation
from kornia.geometry.depth import warp_frame_depth

from filterkit.geometry import backward_warp, flow_into_warped, invert_pose, pose_vec_to_mat, rigid_flow


def constant_flow(dx: float, dy: float, H: int = 4, W: int = 5, B: int = 1, dtype=torch.float32) -> torch.Tensor:
    return torch.tensor([dx, dy], dtype=dtype).view(1, 2, 1, 1).expand(B, 2, H, W).contiguous()


def test_zero_flow_is_the_identity():
    src = torch.rand(2, 3, 4, 5)
    warped, valid = backward_warp(src, constant_flow(0, 0, B=2))
    torch.testing.assert_close(warped, src, atol=1e-6, rtol=0)
    assert valid.shape == (2, 1, 4, 5) and valid.eq(1).all()


def test_integer_flow_shifts_and_marks_the_outside_invalid():
    src = torch.rand(1, 3, 4, 5)
    warped, valid = backward_warp(src, constant_flow(1, -1))  # sample one pixel right and one up
    torch.testing.assert_close(warped[..., 1:, :-1], src[..., :-1, 1:], atol=1e-6, rtol=0)
    assert valid[..., 1:, :-1].eq(1).all() and valid[..., 0, :].eq(0).all() and valid[..., -1].eq(0).all()
    assert warped[..., 0, :].eq(0).all() and warped[..., -1].eq(0).all()


def test_bilinear_hand_values_and_the_half_pixel_border():
    src = torch.tensor([0.0, 10.0, 20.0]).view(1, 1, 1, 3)
    warped, valid = backward_warp(src, constant_flow(0.25, 0.0, H=1, W=3))
    torch.testing.assert_close(warped, torch.tensor([2.5, 12.5, 20.0]).view(1, 1, 1, 3))  # 2.25: border pixel
    assert valid.eq(1).all()
    warped, valid = backward_warp(src, constant_flow(0.6, 0.0, H=1, W=3))  # 2.6 is past the pixel area
    torch.testing.assert_close(warped, torch.tensor([6.0, 16.0, 0.0]).view(1, 1, 1, 3))
    assert valid.flatten().tolist() == [1.0, 1.0, 0.0]


@pytest.mark.parametrize("shape", [(2, 4, 5), (2, 1, 4, 5)])
def test_nearest_warps_long_label_maps_exactly(shape):
    labels = torch.randint(0, 19, shape)
    labels[0, ..., 0, 0] = 255
    flow = constant_flow(0.4, 0.6, B=2)  # rounds to (0, 1): the pixel below
    warped, valid = backward_warp(labels, flow, mode="nearest")
    assert warped.dtype == torch.long and warped.shape == labels.shape
    assert torch.equal(warped[..., :-1, :], labels[..., 1:, :])
    assert warped[..., -1, :].eq(0).all() and valid[..., -1, :].eq(0).all() and valid[..., :-1, :].eq(1).all()
    warped, _ = backward_warp(labels, constant_flow(0.0, 0.0, B=2), mode="nearest")
    assert warped[0, ..., 0, 0] == 255


def test_nearest_on_features_picks_the_nearest_pixel():
    src = torch.rand(1, 2, 4, 5)
    warped, _ = backward_warp(src, constant_flow(-0.7, 0.2), mode="nearest")
    torch.testing.assert_close(warped[..., 1:], src[..., :-1])


@pytest.mark.parametrize("W", [4, 12, 100, 1000])
def test_nearest_rounds_half_a_pixel_up_as_the_forward_warp_does(W):
    columns = torch.arange(W).view(1, 1, W).expand(1, 3, W)
    warped, _ = backward_warp(columns, constant_flow(0.5, 0.0, H=3, W=W), mode="nearest")
    assert warped[0, 0].tolist() == [*range(1, W), W - 1]  # each label moves by one; the last samples the edge
    warped, _ = backward_warp(columns, constant_flow(-0.5, 0.0, H=3, W=W), mode="nearest")
    assert torch.equal(warped, columns)  # x - 0.5 rounds up to x
    rows = torch.arange(W).view(1, W, 1).expand(1, W, 3)
    warped, _ = backward_warp(rows, constant_flow(0.0, 0.5, H=W, W=3), mode="nearest")
    assert warped[0, :, 0].tolist() == [*range(1, W), W - 1]


def test_gradcheck():
    g = torch.Generator().manual_seed(0)
    src = torch.rand(2, 3, 5, 6, generator=g, dtype=torch.float64, requires_grad=True)
    flow = ((torch.rand(2, 2, 5, 6, generator=g, dtype=torch.float64) - 0.5) * 3 + 0.3).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda s, f: backward_warp(s, f)[0], (src, flow))


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match=r"^mode: expected 'bilinear' or 'nearest', got 'bicubic'"):
        backward_warp(torch.rand(1, 1, 4, 5), constant_flow(0, 0), mode="bicubic")
    with pytest.raises(ValueError, match=r"^src: bilinear backward_warp needs a floating-point tensor"):
        backward_warp(torch.zeros(1, 4, 5, dtype=torch.long), constant_flow(0, 0))
    with pytest.raises(ValueError, match=r"^flow: expected shape \(B, 2, H, W\)"):
        backward_warp(torch.rand(1, 1, 4, 5), torch.zeros(1, 3, 4, 5))
    with pytest.raises(ValueError, match=r"^height must agree: src=3, flow=4"):
        backward_warp(torch.rand(1, 1, 3, 5), constant_flow(0, 0))


def test_rigid_flow_of_a_translation_is_f_t_over_z():
    K = pinhole(6, 8, 20.0)
    flow = rigid_flow(torch.full((1, 1, 6, 8), 4.0), translation(0.2, -0.4, 0.0), K)
    torch.testing.assert_close(flow, constant_flow(1.0, -2.0, H=6, W=8))
    torch.testing.assert_close(rigid_flow(torch.rand(1, 1, 6, 8) + 1, torch.eye(4)[None], K), torch.zeros(1, 2, 6, 8))
    with pytest.raises(ValueError, match=r"^batch size must agree: depth=2, T=3, K=1"):
        rigid_flow(torch.ones(2, 1, 6, 8), torch.eye(4).repeat(3, 1, 1), K)


def test_rigid_flow_and_backward_warp_match_kornia_warp_frame_depth():
    """The classic inverse warp: target depth, pose target -> source, sample the source image."""
    g = torch.Generator().manual_seed(0)
    src = torch.rand(2, 3, 12, 16, generator=g, dtype=torch.float64)
    depth_tgt = 3 + torch.rand(2, 1, 12, 16, generator=g, dtype=torch.float64)
    T_src_to_tgt = pose_vec_to_mat(
        torch.tensor([[0.1, 0.0, -0.2, 0.0, 0.02, 0.01], [-0.1, 0.05, 0.1, 0.01, 0, 0]], dtype=torch.float64)
    )
    K = pinhole(12, 16, 14.0, torch.float64).repeat(2, 1, 1)
    flow = rigid_flow(depth_tgt, invert_pose(T_src_to_tgt), K)
    ours, _ = backward_warp(src, flow)
    theirs = warp_frame_depth(src, depth_tgt, invert_pose(T_src_to_tgt), K)
    v, u = torch.meshgrid(
        torch.arange(12.0, dtype=torch.float64), torch.arange(16.0, dtype=torch.float64), indexing="ij"
    )
    x, y = u + flow[:, 0], v + flow[:, 1]
    inner = ((x >= 0) & (x <= 15) & (y >= 0) & (y <= 11)).unsqueeze(1)  # kornia pads with zeros beyond the centres
    torch.testing.assert_close(ours * inner, theirs * inner, atol=1e-10, rtol=0)
    assert inner.double().mean() > 0.6


def test_flow_into_warped_composes_the_warp_and_marks_where_it_is_undefined():
    """A scene moved 3 px right (the flow into the source is -3) and a warp that moved the source 2 px right leave
    1 px to undo; the first 3 columns came from outside the source. A warp that pushes the source 3 px further
    leaves nothing in the last 3 columns of the warped frame."""
    into, valid = flow_into_warped(constant_flow(-3, 0, H=2, W=8), constant_flow(2, 0, H=2, W=8))
    torch.testing.assert_close(into[..., 3:], constant_flow(-1, 0, H=2, W=5))
    assert valid[0, 0, 0].tolist() == [0.0] * 3 + [1.0] * 5
    into, valid = flow_into_warped(constant_flow(0, 0, H=2, W=8), constant_flow(3, 1, H=2, W=8))
    torch.testing.assert_close(into, constant_flow(3, 1, H=2, W=8))
    assert valid[0, 0].tolist() == [[1.0] * 5 + [0.0] * 3, [0.0] * 8]  # row 1 lands below the image
    with pytest.raises(ValueError, match="shape of displacement"):
        flow_into_warped(constant_flow(0, 0), constant_flow(0, 0, W=6))
