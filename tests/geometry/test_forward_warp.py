"""forward_warp: analytic scenes (identity, planes, occlusion, strides), gradients and pose recovery."""

import math

import pytest
import torch
import torch.nn.functional as F
from geometry_scenes import BilinearTexture, pinhole, translation

from filterkit.geometry import (
    backward_warp,
    forward_warp,
    invert_pose,
    pose_vec_to_mat,
    rigid_flow,
    scale_intrinsics,
)


def plane_source_position(u, v, K, Z, t):
    """Where target pixel (u, v) sees a fronto-parallel plane at depth Z after a pure translation t."""
    f, cx, cy = K[0, 0, 0], K[0, 0, 2], K[0, 1, 2]
    return cx + ((u - cx) * (Z + t[2]) - f * t[0]) / Z, cy + ((v - cy) * (Z + t[2]) - f * t[1]) / Z


def target_grid(H, W):
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    return u, v


@pytest.mark.parametrize(("dtype", "atol"), [(torch.float32, 1e-5), (torch.float64, 1e-12)])
def test_identity_pose_returns_src(dtype, atol):
    g = torch.Generator().manual_seed(0)
    src = torch.rand(2, 4, 9, 12, generator=g, dtype=dtype)
    depth = 1 + 9 * torch.rand(2, 1, 9, 12, generator=g, dtype=dtype)  # any depth: nothing moves
    warped, valid = forward_warp(
        src, depth, torch.eye(4, dtype=dtype).repeat(2, 1, 1), pinhole(9, 12, 10.0, dtype).repeat(2, 1, 1)
    )
    assert warped.dtype == valid.dtype == dtype
    assert valid[..., 1:-1, 1:-1].eq(1).all()  # at most a one-pixel border may be lost to rounding
    torch.testing.assert_close(warped * valid, src * valid, atol=atol, rtol=0)


def test_integer_shift_of_a_plane_is_exact_and_leaves_holes_at_the_border():
    src = torch.rand(1, 3, 16, 20)
    K = pinhole(16, 20, 20.0)
    T = translation(-0.4, -0.2, 0.0)  # camera moves right and down: the plane moves 2 px left and 1 px up
    warped, valid = forward_warp(src, torch.full((1, 1, 16, 20), 4.0), T, K)
    torch.testing.assert_close(warped[..., :-1, :-2], src[..., 1:, 2:], atol=1e-5, rtol=0)
    assert valid[..., :-1, :-2].eq(1).all()
    assert valid[..., -1:, :].eq(0).all() and valid[..., -2:].eq(0).all()
    assert warped[..., -2:].eq(0).all() and warped[..., -1:, :].eq(0).all()


def test_a_sub_half_pixel_shift_keeps_every_pixel_at_cityscapes_size():
    H, W, Z, f = 512, 1024, 4.0, 20.0  # indices of the z-buffer beyond 2^19, where float32 steps by 1/16
    src = torch.rand(1, 1, H, W)
    _, valid = forward_warp(src, torch.full((1, 1, H, W), Z), translation(0.49 * Z / f, 0.0, 0.0), pinhole(H, W, f))
    assert valid.eq(1).all()  # each point lands 0.49 px right of its pixel, which it keeps


@pytest.mark.parametrize("tz", [0.4, -0.6, -1.9])  # away from the plane, towards it (x1.14), and x1.6
def test_translated_plane_equals_the_analytic_image(tz):
    H, W, Z = 24, 32, 5.0
    K = pinhole(H, W, 24.0)
    t = (0.31, -0.17, tz)
    texture = BilinearTexture()
    warped, valid = forward_warp(texture.image(H, W), torch.full((1, 1, H, W), Z), translation(*t), K)
    u_s, v_s = plane_source_position(*target_grid(H, W), K.double(), Z, t)
    expected = texture.at(u_s, v_s).float()
    seen = ((u_s > 0.5) & (u_s < W - 1.5) & (v_s > 0.5) & (v_s < H - 1.5))[None, None]
    seen[..., [0, -1], :] = seen[..., [0, -1]] = False  # a crack on the image border has no outer neighbour
    assert valid[seen].eq(1).all(), "every pixel that sees the plane inside the source image is covered"
    between_centres = valid * ((u_s >= 0) & (u_s <= W - 1) & (v_s >= 0) & (v_s <= H - 1))[None, None]
    torch.testing.assert_close(warped * between_centres, expected * between_centres, atol=1e-4, rtol=0)
    assert warped[(valid == 0).expand_as(warped)].eq(0).all()


def test_magnified_plane_has_cracks_without_crack_filling():
    H, W, Z = 24, 32, 5.0
    inner = (slice(None), slice(None), slice(4, -4), slice(4, -4))
    depth, T, K = torch.full((1, 1, H, W), Z), translation(0.0, 0.0, -1.9), pinhole(H, W, 24.0)
    _, raw = forward_warp(torch.rand(1, 1, H, W), depth, T, K, fill_cracks=False)
    _, filled = forward_warp(torch.rand(1, 1, H, W), depth, T, K)
    assert raw[inner].mean() < 0.5  # 1.6x magnification: more than half the pixels are cracks
    assert filled[inner].eq(1).all()


@pytest.mark.parametrize("roll_deg", [1.0, 3.0, 10.0])
def test_magnified_plane_has_no_holes_when_the_camera_also_turns(roll_deg):
    """A rotation slants the skipped columns, so rows and columns of cracks cross where neither pair is covered."""
    H, W = 24, 32
    T = pose_vec_to_mat(torch.tensor([[0.0, 0.0, -1.9, 0.0, 0.0, math.radians(roll_deg)]]))
    _, valid = forward_warp(torch.rand(1, 1, H, W), torch.full((1, 1, H, W), 5.0), T, pinhole(H, W, 24.0))
    assert valid[..., 4:-4, 4:-4].eq(1).all()


@pytest.mark.parametrize("yaw_deg", [0.0, 0.5, 1.0, 2.0])
def test_the_road_ahead_has_no_holes_when_the_camera_drives_towards_it(yaw_deg):
    """A road plane 1.5 m below the camera, 1 m forward: its magnification grows row by row (up to 1.9x here)."""
    H, W, f = 128, 256, 140.0
    rows_below_horizon = torch.arange(H, dtype=torch.float32).view(1, 1, H, 1).expand(1, 1, H, W) - (H - 1) / 2
    depth = (f * 1.5 / rows_below_horizon.clamp(min=2.0)).clamp(max=80.0)
    T = pose_vec_to_mat(torch.tensor([[0.0, 0.0, -1.0, 0.0, math.radians(yaw_deg), 0.0]]))
    _, raw = forward_warp(torch.rand(1, 3, H, W), depth, T, pinhole(H, W, f), fill_cracks=False)
    _, valid = forward_warp(torch.rand(1, 3, H, W), depth, T, pinhole(H, W, f))
    road = (slice(None), slice(None), slice(70, 120), slice(20, -20))  # rows whose points stay in view
    assert raw[road].mean() < 0.9 and valid[road].eq(1).all()


def test_small_rotation_agrees_with_rigid_flow_and_backward_warp():
    """Forward warp with the source depth == backward warp with the target depth (a tilted plane, analytic)."""
    H, W, Z = 24, 32, 6.0
    K = pinhole(H, W, 24.0)
    T = pose_vec_to_mat(torch.tensor([[0.2, -0.1, -0.3, 0.02, -0.03, 0.04]]))
    src = BilinearTexture().image(H, W)
    warped, valid = forward_warp(src, torch.full((1, 1, H, W), Z), T, K)
    # The plane z = Z of the source camera is n . X = Z + n . t in the target camera, n = R e_z.
    n = T[0, :3, 2]
    u, v = target_grid(H, W)
    rays = torch.linalg.inv(K[0]) @ torch.stack((u, v, torch.ones_like(u))).float().view(3, -1)
    depth_tgt = ((Z + n @ T[0, :3, 3]) / (n @ rays)).view(1, 1, H, W)
    expected, seen = backward_warp(src, rigid_flow(depth_tgt, invert_pose(T), K))
    both = valid * seen
    assert both.mean() > 0.7
    torch.testing.assert_close(warped * both, expected * both, atol=1e-3, rtol=0)


def occlusion_scene(shift: float):
    """A far plane (10 m) behind a near square (4 m), camera moved sideways so the far plane moves ``shift`` px."""
    H, W = 20, 40
    K = pinhole(H, W, 20.0)
    depth = torch.full((1, 1, H, W), 10.0)
    depth[..., 6:14, 15:25] = 4.0
    indicator = (depth < 5).float()  # 1 on the square
    src = torch.cat((indicator, torch.rand(1, 1, H, W)), dim=1)
    return src, depth, translation(-shift * 10.0 / 20.0, 0.0, 0.0), K


def test_occluding_square_stays_whole_and_the_far_plane_does_not_bleed_through():
    src, depth, T, K = occlusion_scene(shift=2.0)  # far plane moves 2 px left, the square 5 px
    warped, valid = forward_warp(src, depth, T, K)
    square = (slice(None), slice(None), slice(6, 14), slice(10, 20))
    assert valid[square].eq(1).all()
    assert warped[square][:, 0].eq(1).all(), "far-plane points landing behind the square must lose the z-buffer"
    torch.testing.assert_close(warped[square][:, 1], src[..., 6:14, 15:25][:, 1])
    disoccluded = (slice(None), slice(None), slice(6, 14), slice(20, 23))  # seen by neither camera
    assert valid[disoccluded].eq(0).all() and warped[disoccluded].eq(0).all()
    far = valid.bool().expand_as(warped).clone()
    far[square] = False
    assert warped[:, 0][far[:, 0]].eq(0).all(), "the square does not spill onto the far plane"
    torch.testing.assert_close(warped[:, 1, :, :23][far[:, 1, :, :23]], src[:, 1, :, 2:25][far[:, 1, :, :23]])


def test_a_magnified_occluder_hides_the_far_plane_in_its_cracks():
    """Moving 2 m towards a square at 4 m magnifies it 2x: far-plane points that land between its splatted points
    must not show through."""
    src, depth, _, K = occlusion_scene(shift=0.0)
    warped, valid = forward_warp(src, depth, translation(0.0, 0.0, -2.0), K)
    raw, _ = forward_warp(src, depth, translation(0.0, 0.0, -2.0), K, fill_cracks=False)
    # The square's pixels 6..13 x 15..24 about the centre (19.5, 9.5) double in size: rows 2..17, columns 10..29.
    inner = (slice(None), slice(None), slice(3, 17), slice(11, 29))
    assert valid[inner].eq(1).all() and warped[:, :1][inner].eq(1).all()
    assert raw[:, :1][inner].mean() < 0.5  # without crack filling: holes and the far plane


def test_occlusion_at_a_sub_pixel_shift():
    src, depth, T, K = occlusion_scene(shift=1.84)  # the square moves 4.6 px
    warped, valid = forward_warp(src, depth, T, K)
    inner_square = (slice(None), 0, slice(7, 13), slice(11, 20))
    assert valid[:, 0][inner_square[1:]].eq(1).all()
    torch.testing.assert_close(warped[inner_square], torch.ones(1, 6, 9))
    assert valid[0, 0, 6:14, 21:23].eq(0).all()  # the middle of the disoccluded strip stays a hole
    far = warped[:, 0, :, 2:8]
    torch.testing.assert_close(far, torch.zeros_like(far))


@pytest.mark.parametrize("t", [(0.37, -0.21, 0.0), (0.37, -0.21, -0.6)])
def test_features_at_stride_8_warp_like_the_image_at_stride_1(t):
    H, W, s = 64, 96, 8
    K, depth = pinhole(H, W, 48.0), torch.full((1, 1, H, W), 5.0)
    rgb = BilinearTexture().image(H, W)
    mix = torch.randn(64, 3, generator=torch.Generator().manual_seed(0))
    features = torch.einsum("kc,bchw->bkhw", mix, F.avg_pool2d(rgb, s))  # 64 channels at stride 8
    coarse, coarse_valid = forward_warp(
        features, depth[..., ::s, ::s], translation(*t), scale_intrinsics(K, 1 / s, 1 / s)
    )
    fine, fine_valid = forward_warp(rgb, depth, translation(*t), K)
    expected = torch.einsum("kc,bchw->bkhw", mix, F.avg_pool2d(fine, s))
    both = coarse_valid * (F.avg_pool2d(fine_valid, s) == 1)
    assert both.mean() > 0.5
    torch.testing.assert_close(coarse * both, expected * both, atol=1e-4, rtol=0)


def test_batch_elements_are_warped_independently():
    g = torch.Generator().manual_seed(1)
    src, depth = torch.rand(2, 3, 10, 12, generator=g), 3 + torch.rand(2, 1, 10, 12, generator=g)
    T = pose_vec_to_mat(torch.tensor([[0.1, 0.0, -0.2, 0.0, 0.02, 0.0], [-0.2, 0.1, 0.1, 0.01, 0.0, -0.03]]))
    K = torch.cat((pinhole(10, 12, 10.0), pinhole(10, 12, 14.0)))
    warped, valid = forward_warp(src, depth, T, K)
    for b in range(2):
        alone, alone_valid = forward_warp(src[b : b + 1], depth[b : b + 1], T[b : b + 1], K[b : b + 1])
        torch.testing.assert_close(warped[b : b + 1], alone)
        torch.testing.assert_close(valid[b : b + 1], alone_valid)


def test_points_behind_the_camera_are_dropped():
    warped, valid = forward_warp(
        torch.rand(1, 3, 8, 8), torch.full((1, 1, 8, 8), 2.0), translation(0, 0, -3.0), pinhole(8, 8, 8.0)
    )
    assert valid.eq(0).all() and warped.eq(0).all()


def test_gradcheck_on_the_smooth_parts():
    """Away from the rounding of the splat and the kinks of bilinear sampling, the warp is smooth in all inputs."""
    g = torch.Generator().manual_seed(0)
    src = torch.rand(1, 2, 5, 6, generator=g, dtype=torch.float64, requires_grad=True)
    depth = (4 + torch.rand(1, 1, 5, 6, generator=g, dtype=torch.float64)).requires_grad_(True)
    vec = torch.tensor([[0.05, -0.03, 0.1, 0.01, -0.02, 0.015]], dtype=torch.float64, requires_grad=True)
    K = pinhole(5, 6, 6.0, torch.float64)
    assert torch.autograd.gradcheck(lambda s, d, p: forward_warp(s, d, pose_vec_to_mat(p), K)[0], (src, depth, vec))


def smooth_texture(H, W, seed=0):
    noise = torch.rand(1, 3, H // 6, W // 6, generator=torch.Generator().manual_seed(seed))
    return F.interpolate(noise, size=(H, W), mode="bicubic", align_corners=False)


def tilted_plane(H, W, K):
    """Depth of the plane n . X = 2 m, n ~ (0.2, 1, 1): like a road, it recedes towards the top (1.8 to 7.6 m)."""
    n = torch.tensor([0.2, 1.0, 1.0]) / torch.tensor([0.2, 1.0, 1.0]).norm()
    u, v = target_grid(H, W)
    rays = torch.linalg.inv(K[0]) @ torch.stack((u, v, torch.ones_like(u))).float().view(3, -1)
    return (2.0 / (n @ rays)).view(1, 1, H, W)


def photometric_l1(warped, valid, target, target_valid):
    mask = valid * target_valid
    return ((warped - target).abs() * mask).sum() / mask.sum()


def test_photometric_loss_has_finite_nonzero_gradients_on_depth_and_all_pose_parameters():
    H, W = 30, 40
    K = pinhole(H, W, 30.0)
    src, depth = smooth_texture(H, W), tilted_plane(H, W, K)
    vec_true = torch.tensor([[0.1, -0.05, 0.2, 0.01, -0.02, 0.015]])
    target, target_valid = forward_warp(src, depth, pose_vec_to_mat(vec_true), K)
    vec = (vec_true + torch.tensor([[0.03, 0.02, -0.03, 0.005, 0.005, -0.005]])).requires_grad_(True)
    depth = depth.clone().requires_grad_(True)
    photometric_l1(*forward_warp(src, depth, pose_vec_to_mat(vec), K), target, target_valid).backward()
    assert torch.isfinite(vec.grad).all() and vec.grad.abs().min() > 0
    assert torch.isfinite(depth.grad).all() and depth.grad.abs().max() > 0


def test_gradient_descent_recovers_the_pose_of_a_plane():
    H, W = 40, 56
    K = pinhole(H, W, 40.0)
    src, depth = smooth_texture(H, W, seed=1), tilted_plane(H, W, K)
    vec_true = torch.tensor([[0.1, -0.05, 0.2, 0.01, -0.02, 0.015]])
    target, target_valid = forward_warp(src, depth, pose_vec_to_mat(vec_true), K)
    vec = (vec_true + torch.tensor([[0.04, -0.04, 0.05, -0.01, 0.01, 0.01]])).requires_grad_(True)
    optimiser = torch.optim.Adam([vec], lr=1e-2)
    schedule = torch.optim.lr_scheduler.ExponentialLR(optimiser, gamma=0.97)
    for _ in range(150):
        optimiser.zero_grad()
        photometric_l1(*forward_warp(src, depth, pose_vec_to_mat(vec), K), target, target_valid).backward()
        optimiser.step()
        schedule.step()
    error = (vec.detach() - vec_true).abs()[0]
    assert error[:3].max() < 1e-3, error  # metres, from 0.04 to 0.05
    assert error[3:].max() < 1e-3, error  # radians, from 0.01


def test_shape_errors_name_the_tensor():
    src, depth, T, K = torch.rand(1, 3, 8, 8), torch.ones(1, 1, 8, 8), torch.eye(4)[None], pinhole(8, 8, 8.0)
    with pytest.raises(ValueError, match=r"^depth: expected shape \(B, 1, H, W\), got \(1, 8, 8\)"):
        forward_warp(src, depth[0], T, K)
    with pytest.raises(ValueError, match=r"^T_src_to_tgt: expected shape \(B, 4, 4\)"):
        forward_warp(src, depth, T[:, :3], K)
    with pytest.raises(ValueError, match=r"^width must agree: src=8, depth=7"):
        forward_warp(src, depth[..., :7], T, K)


def test_the_gradient_free_path_gives_the_same_warp():
    """Without gradients the z-buffer holds depths, with them keys naming the winning points: the same result."""
    src, depth, T, K = occlusion_scene(shift=1.84)
    T = T @ pose_vec_to_mat(torch.tensor([[0.0, 0.1, -2.0, 0.01, 0.02, 0.0]]))  # magnified: cracks to fill
    with torch.no_grad():
        expected = forward_warp(src, depth, T, K)
    warped, valid = forward_warp(src, depth.requires_grad_(True), T, K)
    assert warped.requires_grad
    torch.testing.assert_close(warped, expected[0], atol=0, rtol=0)
    torch.testing.assert_close(valid, expected[1], atol=0, rtol=0)


def test_pixels_without_depth_are_holes():
    """Depth 0 (no measurement) is closer than min_depth: the point is dropped, even under the identity pose."""
    src, depth = torch.rand(1, 2, 9, 9), torch.full((1, 1, 9, 9), 3.0)
    depth[..., 3:6, 3:6] = 0.0
    warped, valid = forward_warp(src, depth, torch.eye(4)[None], pinhole(9, 9, 9.0))
    assert valid[..., 3:6, 3:6].eq(0).all() and warped[..., 3:6, 3:6].eq(0).all()
    assert valid.sum() == 81 - 9


@pytest.mark.parametrize("grad", [False, True])
def test_points_whose_depth_is_not_finite_are_dropped(grad):
    """A NaN or infinite depth (a diverged depth head) leaves holes, not an index error, with and without gradient."""
    src, depth = torch.rand(1, 2, 9, 9), torch.full((1, 1, 9, 9), 3.0)
    depth[0, 0, 2, 2], depth[0, 0, 4, 5], depth[0, 0, 6, 1] = float("nan"), float("inf"), -float("inf")
    depth.requires_grad_(grad)
    warped, valid = forward_warp(src, depth, translation(0.1, 0, 0), pinhole(9, 9, 9.0), fill_cracks=False)
    finite = depth.detach().nan_to_num(3.0, 3.0, 3.0)
    expected, expected_valid = forward_warp(src, finite, translation(0.1, 0, 0), pinhole(9, 9, 9.0),
                                            fill_cracks=False)
    dropped = expected_valid.sum() - valid.sum()
    assert torch.isfinite(warped).all() and 1 <= dropped <= 3
    assert torch.equal(warped * valid, expected * valid)  # where the rest landed, as without them


def test_a_source_point_without_depth_does_not_hide_what_the_moved_camera_sees():
    """Depth 0 with the camera moved backwards would give the point the depth t_z: it must not win at the epipole."""
    src, depth = torch.rand(1, 1, 9, 9), torch.full((1, 1, 9, 9), 3.0)
    depth[..., :2, :2] = 0.0
    _, valid = forward_warp(src, depth, translation(0.0, 0.0, 0.3), pinhole(9, 9, 9.0))
    _, reference = forward_warp(src, torch.full((1, 1, 9, 9), 3.0), translation(0.0, 0.0, 0.3), pinhole(9, 9, 9.0))
    assert valid[0, 0, 4, 4] == 1 and torch.equal(valid[..., 3:, 3:], reference[..., 3:, 3:])


def test_under_bfloat16_autocast_the_warp_is_the_float32_one():
    H, W, f = 64, 128, 60.0
    src = torch.rand(1, 8, H, W)
    depth = torch.full((1, 1, H, W), 12.0)
    T = pose_vec_to_mat(torch.tensor([[0.0, 0.0, 0.8, 0.0, 0.01, 0.0]]))
    K = pinhole(H, W, f)
    warped, valid = forward_warp(src, depth, T, K)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        warped16, valid16 = forward_warp(src.bfloat16(), depth.bfloat16(), T.bfloat16(), K)
        flow = torch.full((1, 2, H, W), 0.3)
        flow[:, 0] = torch.linspace(-3.0, 3.0, W)
        moved16, _ = backward_warp(src.bfloat16(), flow.bfloat16())
    assert warped16.dtype == valid16.dtype == torch.bfloat16
    assert (valid16 != valid).float().mean() < 0.01  # in bfloat16 the z-buffer's indices collided: 81-90 %
    torch.testing.assert_close((warped16 * valid16).float(), warped * valid, atol=0.02, rtol=0.01)
    moved, _ = backward_warp(src, flow.bfloat16().float())
    torch.testing.assert_close(moved16.float(), moved, atol=0.01, rtol=0.01)
