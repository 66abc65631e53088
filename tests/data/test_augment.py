"""Clip augmentation keeps images, labels, flow, poses and intrinsics consistent."""

from __future__ import annotations

import pydantic
import pytest
import torch

from filterkit.data.augment import (
    AugmentArgs,
    ColorJitterArgs,
    augment_clip,
    color_jitter_clip,
    crop_clip,
    hflip_clip,
    item_generator,
    prepare_clip,
    resize_clip,
)
from filterkit.data.calibration import intrinsics_matrix
from filterkit.data.sample import Clip
from filterkit.errors import DataError
from filterkit.geometry import euler_to_rotation

T, H, W = 2, 32, 64
FX, FY, CX, CY = 40.0, 36.0, 30.0, 14.0
INNER = (..., slice(3, -3), slice(3, -3))  # antialiased resampling reproduces affine images exactly away from borders


def make_clip(**extra) -> Clip:
    """A clip whose images are 'ray images': R and G are affine in x/z and y/z of the pixel's ray under K."""
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    ray_x, ray_y = (u - CX) / FX, (v - CY) / FY
    noise = torch.rand(H, W, generator=torch.Generator().manual_seed(0))
    images = torch.stack((0.5 + 0.25 * ray_x, 0.5 + 0.25 * ray_y, noise))
    return Clip(
        images=images.expand(T, 3, H, W).clone(),
        K=intrinsics_matrix(FX, FY, CX, CY),
        labels=(torch.arange(W) // 8).expand(T, H, W).clone(),
        label_mask=torch.tensor([False, True]),
        frame_ids=torch.tensor([3, 4]),
        **extra,
    )


def reprojected(clip: Clip, mirrored: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Where ``clip.K`` projects the ray stored in each pixel, and the pixel itself, each ``(T, 2, H, W)``.

    ``mirrored``: the clip was flipped, so the scene (and the stored rays) are mirrored, ``x -> -x``.
    """
    h, w = clip.images.shape[-2:]
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    ray = (clip.images[:, :2] - 0.5) / 0.25
    ray_x = -ray[:, 0] if mirrored else ray[:, 0]
    K = clip.K
    projected = torch.stack((K[0, 0] * ray_x + K[0, 2], K[1, 1] * ray[:, 1] + K[1, 2]), dim=1)
    return projected, torch.stack((u, v)).expand_as(projected)


def test_crop_shifts_principal_point_by_the_corner():
    clip = crop_clip(make_clip(), top=4, left=10, height=20, width=40)
    assert clip.images.shape == (T, 3, 20, 40)
    torch.testing.assert_close(clip.K, intrinsics_matrix(FX, FY, CX - 10, CY - 4))
    torch.testing.assert_close(*reprojected(clip), atol=1e-4, rtol=0)
    assert clip.labels[0, 0].tolist() == [(c + 10) // 8 for c in range(40)]


def test_crop_outside_the_image_is_an_error():
    with pytest.raises(ValueError, match="not inside the 32x64 image"):
        crop_clip(make_clip(), top=20, left=0, height=20, width=10)


def test_resize_scales_K_with_the_pixel_area_model_and_flow_with_the_image():
    flow = torch.stack((torch.full((T, H, W), 3.0), torch.full((T, H, W), -2.0)), dim=1)
    clip = resize_clip(make_clip(flow=flow, depth=torch.full((T, 1, H, W), 7.0)), (16, 32))
    # fx' = sx fx, cx' = sx (cx + 0.5) - 0.5 for sx = sy = 1/2.
    torch.testing.assert_close(clip.K, intrinsics_matrix(20.0, 18.0, 14.75, 6.75))
    torch.testing.assert_close(clip.flow[:, 0], torch.full((T, 16, 32), 1.5))
    torch.testing.assert_close(clip.flow[:, 1], torch.full((T, 16, 32), -1.0))
    assert clip.depth.unique().tolist() == [7.0] and clip.labels.dtype == torch.int64
    assert clip.labels[0, 0].tolist() == [c // 4 for c in range(32)]
    projected, pixels = reprojected(clip)
    torch.testing.assert_close(projected[INNER], pixels[INNER], atol=1e-4, rtol=0)


def test_hflip_mirrors_K_flow_and_poses_and_is_an_involution():
    flow = torch.randn(T, 2, H, W, generator=torch.Generator().manual_seed(1))
    R = euler_to_rotation(torch.tensor([[0.1, 0.2, 0.3]]))[0]
    pose = torch.eye(4)
    pose[:3, :3], pose[:3, 3] = R, torch.tensor([1.0, 2.0, 3.0])
    poses = pose.expand(T, 4, 4).clone()
    clip = make_clip(flow=flow, poses=poses, moving=torch.rand(T, 1, H, W) > 0.5)
    flipped = hflip_clip(clip)
    torch.testing.assert_close(flipped.K, intrinsics_matrix(FX, FY, W - 1 - CX, CY))
    torch.testing.assert_close(flipped.flow[:, 0], -flow[:, 0].flip(-1))
    torch.testing.assert_close(flipped.flow[:, 1], flow[:, 1].flip(-1))
    torch.testing.assert_close(flipped.poses[0, :3, 3], torch.tensor([-1.0, 2.0, 3.0]))
    mirror = torch.diag(torch.tensor([-1.0, 1.0, 1.0]))
    torch.testing.assert_close(flipped.poses[0, :3, :3], mirror @ R @ mirror)
    # the flipped image shows the mirrored scene (x -> -x) through the camera flip_intrinsics describes
    torch.testing.assert_close(*reprojected(flipped, mirrored=True), atol=1e-4, rtol=0)
    twice = hflip_clip(flipped)
    for name in ("images", "K", "labels", "flow", "poses", "moving"):
        torch.testing.assert_close(getattr(twice, name), getattr(clip, name))


def test_color_jitter_is_shared_by_the_clip_or_drawn_per_frame():
    clip = make_clip()
    brightness = ColorJitterArgs(brightness=0.3, contrast=0.0, saturation=0.0, hue=0.0)
    shared = color_jitter_clip(clip, brightness, torch.Generator().manual_seed(0))
    ratio = shared.images[:, :2] / clip.images[:, :2]  # the ray channels stay below 1 after a factor of at most 1.3
    assert torch.allclose(ratio, ratio.flatten()[0], atol=1e-4) and abs(ratio.flatten()[0].item() - 1) > 1e-3
    per_frame = color_jitter_clip(clip, brightness.model_copy(update={"per_clip": False}),
                                  torch.Generator().manual_seed(0))
    assert not torch.allclose(per_frame.images[0], per_frame.images[1], atol=1e-3)
    full = color_jitter_clip(clip, ColorJitterArgs(hue=0.2), torch.Generator().manual_seed(3))
    assert full.images.min() >= 0 and full.images.max() <= 1
    torch.testing.assert_close(full.images[0], full.images[1])
    assert full.K is clip.K and full.labels is clip.labels


def test_augment_clip_keeps_rays_consistent_with_K_and_is_deterministic():
    args = AugmentArgs(crop_scale=(0.5, 0.9), hflip=True, color_jitter=None)
    flips = set()
    for seed in range(8):
        clip = augment_clip(make_clip(), args, (16, 32), torch.Generator().manual_seed(seed))
        assert clip.images.shape == (T, 3, 16, 32)
        mirrored = bool(clip.images[0, 0, :, -1].mean() < clip.images[0, 0, :, 0].mean())  # ray x grows with u
        projected, pixels = reprojected(clip, mirrored)
        # antialiased resampling shifts these affine images by < 0.07 px; a flip or crop mistake costs whole pixels
        torch.testing.assert_close(projected[INNER], pixels[INNER], atol=0.1, rtol=0)
        flips.add(mirrored)
        again = augment_clip(make_clip(), args, (16, 32), torch.Generator().manual_seed(seed))
        torch.testing.assert_close(again.images, clip.images)
        torch.testing.assert_close(again.K, clip.K)
    assert flips == {False, True}


def test_item_generator_depends_on_seed_epoch_and_index_only():
    def draw(*key):
        return torch.rand(4, generator=item_generator(*key))

    torch.testing.assert_close(draw(0, 1, 2), draw(0, 1, 2))
    for other in ((1, 1, 2), (0, 2, 2), (0, 1, 3)):
        assert not torch.equal(draw(0, 1, 2), draw(*other))


def test_prepare_clip_drops_the_hood_without_touching_K_then_resizes():
    clip = prepare_clip(make_clip(), hood_crop=8, size=None, augmentation=None, generator=torch.Generator())
    assert clip.images.shape == (T, 3, 24, 64)
    torch.testing.assert_close(clip.K, intrinsics_matrix(FX, FY, CX, CY))
    resized = prepare_clip(make_clip(), hood_crop=8, size=(12, 32), augmentation=None, generator=torch.Generator())
    torch.testing.assert_close(resized.K, intrinsics_matrix(20.0, 18.0, 14.75, 6.75))
    half = prepare_clip(make_clip(), hood_crop=16, size=None, augmentation=None, generator=torch.Generator())
    assert half.images.shape == (T, 3, 16, 64)
    with pytest.raises(DataError, match=r"hood_crop=17 drops more than half the rows of the 32x64 frames of "
                                        r"sequence '\w*'.* at most 16 here"):
        prepare_clip(make_clip(), hood_crop=17, size=None, augmentation=None, generator=torch.Generator())


def test_augment_args_reject_bad_crop_scale():
    with pytest.raises(pydantic.ValidationError, match="crop_scale"):
        AugmentArgs(crop_scale=(0.8, 0.5))
    with pytest.raises(pydantic.ValidationError, match="extra"):
        AugmentArgs(flip=True)
