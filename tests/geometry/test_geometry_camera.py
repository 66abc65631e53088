"""Pinhole camera: backprojection and projection (against kornia) and the intrinsics of resized, cropped and
flipped images."""

import pytest
import torch
import torch.nn.functional as F
from geometry_scenes import pinhole
from kornia.geometry.camera import project_points
from kornia.geometry.depth import depth_to_3d

from filterkit.geometry import backproject, crop_intrinsics, flip_intrinsics, project, scale_intrinsics


def random_camera(skew: float = 0.3) -> torch.Tensor:
    """Two cameras; the second has another focal length and principal point, and ``skew``."""
    K = pinhole(6, 8, 7.0, torch.float64).repeat(2, 1, 1)
    K[1, 0, 0], K[1, 1, 2], K[1, 0, 1] = 9.0, 2.2, skew
    return K


def test_backproject_hand_value():
    K = torch.tensor([[[2.0, 0.0, 1.0], [0.0, 4.0, 1.0], [0.0, 0.0, 1.0]]])
    points = backproject(torch.full((1, 1, 3, 3), 4.0), K)
    torch.testing.assert_close(points[0, :, 2, 0], torch.tensor([-2.0, 1.0, 4.0]))  # u=0, v=2: (0-1)*4/2, (2-1)*4/4


def test_backproject_agrees_with_kornia():  # kornia reads fx, fy, cx, cy only: no skew
    depth = torch.rand(2, 1, 6, 8, dtype=torch.float64) + 1
    K = random_camera(skew=0.0)
    torch.testing.assert_close(backproject(depth, K), depth_to_3d(depth, K), atol=1e-12, rtol=0)


def test_project_agrees_with_kornia():  # no skew, as above
    depth = torch.rand(2, 1, 6, 8, dtype=torch.float64) + 1
    K = random_camera(skew=0.0)
    points = backproject(depth, K) + torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64).view(1, 3, 1, 1)
    pixels, z = project(points, K)
    expected = project_points(points.permute(0, 2, 3, 1), K[:, None, None]).permute(0, 3, 1, 2)
    torch.testing.assert_close(pixels, expected, atol=1e-12, rtol=0)
    torch.testing.assert_close(z, points[:, 2:])


def test_project_inverts_backproject():
    depth = torch.rand(2, 1, 6, 8, dtype=torch.float64) + 1
    K = random_camera()
    pixels, z = project(backproject(depth, K), K)
    v, u = torch.meshgrid(torch.arange(6.0, dtype=torch.float64), torch.arange(8.0, dtype=torch.float64), indexing="ij")
    torch.testing.assert_close(pixels, torch.stack((u, v)).expand(2, 2, 6, 8), atol=1e-12, rtol=0)
    torch.testing.assert_close(z, depth)


@pytest.mark.parametrize("stride", [2, 8])
def test_scale_intrinsics_matches_average_pooling(stride):
    """The ray through a pixel of the pooled map is the ray through the centre of its block in the image."""
    H, W = 4 * stride, 6 * stride
    K = pinhole(H, W, 30.0, torch.float64)
    K[0, 0, 2] += 1.3
    depth = torch.full((1, 1, H, W), 5.0, dtype=torch.float64)
    fine = backproject(depth, K)
    coarse = backproject(depth[..., ::stride, ::stride], scale_intrinsics(K, 1 / stride, 1 / stride))
    torch.testing.assert_close(coarse, F.avg_pool2d(fine, stride), atol=1e-12, rtol=0)


def test_scale_intrinsics_matches_bilinear_resize():
    """F.interpolate(align_corners=False) samples the image at u = (u' + 0.5) / s - 0.5: the same rays."""
    K = pinhole(6, 8, 10.0, torch.float64)
    fine = backproject(torch.ones(1, 1, 6, 8, dtype=torch.float64), K)
    resized = F.interpolate(fine, size=(9, 12), mode="bilinear", align_corners=False)
    coarse = backproject(torch.ones(1, 1, 9, 12, dtype=torch.float64), scale_intrinsics(K, 1.5, 1.5))
    torch.testing.assert_close(coarse[..., 1:-1, 1:-1], resized[..., 1:-1, 1:-1], atol=1e-12, rtol=0)


def test_crop_intrinsics_gives_the_rays_of_the_crop():
    K = random_camera()
    depth = torch.rand(2, 1, 6, 8, dtype=torch.float64) + 1
    cropped = backproject(depth[..., 2:5, 3:7], crop_intrinsics(K, 3, 2))
    torch.testing.assert_close(cropped, backproject(depth, K)[..., 2:5, 3:7], atol=1e-12, rtol=0)


def test_flip_intrinsics_sees_the_mirrored_scene():
    K = random_camera()
    depth = torch.rand(2, 1, 6, 8, dtype=torch.float64) + 1
    flipped = backproject(depth.flip(-1), flip_intrinsics(K, 8))
    mirrored = backproject(depth, K).flip(-1) * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64).view(1, 3, 1, 1)
    torch.testing.assert_close(flipped, mirrored, atol=1e-12, rtol=0)


def test_shape_errors_name_the_tensor():
    with pytest.raises(ValueError, match=r"^depth: expected shape \(B, 1, H, W\), got \(2, 3, 4, 4\)"):
        backproject(torch.ones(2, 3, 4, 4), torch.eye(3)[None].repeat(2, 1, 1))
    with pytest.raises(ValueError, match=r"^batch size must agree: depth=2, K=1"):
        backproject(torch.ones(2, 1, 4, 4), torch.eye(3)[None])
    with pytest.raises(ValueError, match=r"^K: expected shape \(B, 3, 3\)"):
        scale_intrinsics(torch.eye(3), 0.5, 0.5)
