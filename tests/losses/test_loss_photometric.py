"""SSIM (hand values, kornia), photometric error and the auto-masked minimum reprojection loss."""

import kornia
import pytest
import torch

from filterkit.losses import matched_gain, min_reprojection_error, min_reprojection_loss, photometric_error, ssim

C1, C2 = 0.01**2, 0.03**2


def ssim_by_hand(a: list[float], b: list[float]) -> float:
    """SSIM of two windows of pixel values, population statistics."""
    n = len(a)
    mu_a, mu_b = sum(a) / n, sum(b) / n
    var_a = sum((x - mu_a) ** 2 for x in a) / n
    var_b = sum((x - mu_b) ** 2 for x in b) / n
    cov = sum((x - mu_a) * (y - mu_b) for x, y in zip(a, b)) / n
    return (2 * mu_a * mu_b + C1) * (2 * cov + C2) / ((mu_a**2 + mu_b**2 + C1) * (var_a + var_b + C2))


def test_ssim_hand_value_at_the_centre_of_a_3x3_image():
    a = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.9]
    b = [0.3, 0.2, 0.25, 0.1, 0.6, 0.4, 0.8, 0.5, 0.7]
    x, y = (torch.tensor(v, dtype=torch.float64).view(1, 1, 3, 3) for v in (a, b))
    assert ssim(x, y)[0, 0, 1, 1].item() == pytest.approx(ssim_by_hand(a, b), abs=1e-12)


def test_ssim_reflects_at_the_border():
    a = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.9]
    b = [0.3, 0.2, 0.25, 0.1, 0.6, 0.4, 0.8, 0.5, 0.7]
    x, y = (torch.tensor(v, dtype=torch.float64).view(1, 1, 3, 3) for v in (a, b))
    corner = [4, 3, 4, 1, 0, 1, 4, 3, 4]  # the 3x3 window of pixel (0, 0) under reflection padding: rows 1 0 1
    assert ssim(x, y)[0, 0, 0, 0].item() == pytest.approx(
        ssim_by_hand([a[i] for i in corner], [b[i] for i in corner]), abs=1e-12
    )


def test_ssim_of_an_image_with_itself_is_one_and_it_is_symmetric():
    x, y = torch.rand(2, 3, 6, 7), torch.rand(2, 3, 6, 7)
    torch.testing.assert_close(ssim(x, x), torch.ones(2, 3, 6, 7))
    torch.testing.assert_close(ssim(x, y), ssim(y, x))
    assert ssim(x, 1 - x).min() < 0  # anti-correlated content


def test_ssim_agrees_with_kornia_where_the_window_does_not_matter():
    """kornia uses a Gaussian window; on images constant over every window both reduce to the luminance term."""
    values = torch.tensor([0.0, 0.2, 0.5, 0.9], dtype=torch.float64)
    x = values.view(1, 4, 1, 1).expand(2, 4, 5, 5)
    y = values.flip(0).view(1, 4, 1, 1).expand(2, 4, 5, 5)
    theirs = kornia.metrics.ssim(x, y, window_size=3, eps=0.0)
    torch.testing.assert_close(ssim(x, y), theirs, atol=1e-12, rtol=0)
    expected = (2 * values * values.flip(0) + C1) / (values**2 + values.flip(0) ** 2 + C1)
    torch.testing.assert_close(ssim(x, y)[0, :, 0, 0], expected)


def test_photometric_error_hand_values():
    pred, target = torch.zeros(1, 3, 4, 4, dtype=torch.float64), torch.full((1, 3, 4, 4), 0.5, dtype=torch.float64)
    structure = C1 / (0.25 + C1)  # SSIM of two flat images 0 and 0.5
    expected = 0.85 / 2 * (1 - structure) + 0.15 * 0.5
    torch.testing.assert_close(photometric_error(pred, target), torch.full((1, 1, 4, 4), expected, dtype=torch.float64))
    pred = torch.rand(2, 3, 4, 4)
    target = torch.rand(2, 3, 4, 4)
    torch.testing.assert_close(photometric_error(pred, target, alpha=0.0), (pred - target).abs().mean(1, keepdim=True))
    torch.testing.assert_close(photometric_error(target, target), torch.zeros(2, 1, 4, 4))


def frames(H=8, W=10, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [torch.rand(1, 3, H, W, generator=g) for _ in range(3)]


def test_a_perfect_warp_wins_and_trains():
    target, src_a, src_b = frames()
    ones = torch.ones(1, 1, 8, 10)
    error, automask = min_reprojection_error([target.clone(), src_b], [ones, ones], [src_a, src_b], target)
    assert error.abs().max() < 1e-6
    assert automask.eq(1).all()


def test_holes_never_count_as_a_zero_error():
    target, src_a, _ = frames()
    target[..., :, :4] = 0.0
    warped, valid = target.clone(), torch.ones(1, 1, 8, 10)
    warped[..., :4], valid[..., :4] = 0.0, 0.0  # holes where the warp, 0, matches the black target
    error, automask = min_reprojection_error([warped], [valid], [src_a], target, tie_noise=0.0)
    identity = photometric_error(src_a, target)
    torch.testing.assert_close(error[..., :5], identity[..., :5])  # the holes and the ring beside them
    assert automask[..., :5].eq(0).all()
    assert error[..., 6:].abs().max() < 1e-6 and automask[..., 6:].eq(1).all()


def test_auto_masking_keeps_the_identity_error_of_static_pixels():
    target, src_a, src_b = frames()
    static = src_a.clone()
    static[..., 4:, :] = target[..., 4:, :]  # the bottom half does not move: unwarped source == target
    ones = torch.ones(1, 1, 8, 10)
    error, automask = min_reprojection_error([src_b], [ones], [static], target)
    assert automask[..., 5:, :].eq(0).all()
    assert error[..., 5:, :].abs().max() < 1e-4  # the identity error (SSIM 1, L1 0) plus the tie noise


def test_per_pixel_minimum_over_sources_and_the_mean():
    target, src_a, src_b = frames()
    ones = torch.ones(1, 1, 8, 10)
    warped = [target + 0.1, target - 0.3]
    error, _ = min_reprojection_error(warped, [ones, ones], [src_a, src_b], target, tie_noise=0.0)
    candidates = torch.cat([photometric_error(x, target) for x in (src_a, src_b, *warped)], 1)
    torch.testing.assert_close(error, candidates.min(1, keepdim=True).values)
    torch.manual_seed(0)
    loss = min_reprojection_loss(warped, [ones, ones], [src_a, src_b], target)
    torch.manual_seed(0)
    torch.testing.assert_close(loss, min_reprojection_error(warped, [ones, ones], [src_a, src_b], target)[0].mean())


def test_gradient_reaches_the_warp_only_where_it_wins():
    target, src_a, _ = frames()
    src_a[..., :4] = target[..., :4]  # the left columns are static: the identity wins there
    warped = (target + 0.3).requires_grad_(True)
    min_reprojection_loss([warped], [torch.ones(1, 1, 8, 10)], [src_a], target).backward()
    assert warped.grad[..., :2].eq(0).all()  # pixels 0-2 see only static columns; SSIM reaches one column out
    assert warped.grad[..., 5:].abs().min() > 0


def test_matched_gain_undoes_a_gain_per_channel_over_the_valid_pixels_and_is_a_constant():
    target = torch.rand(2, 3, 6, 8) + 0.1
    gains = torch.tensor([[1.6, 1.5, 1.7], [0.6, 0.65, 0.55]]).view(2, 3, 1, 1)
    valid = torch.ones(2, 1, 6, 8)
    valid[:, :, :, :3] = 0
    image = (target * gains).requires_grad_()
    image_outside = image.detach().clone()
    image_outside[..., :3] = 0.9  # pixels outside the valid area do not change the gain
    assert torch.allclose(matched_gain(image, target, valid)[..., 3:], target[..., 3:], atol=1e-6)
    assert torch.allclose(matched_gain(image_outside, target, valid)[..., 3:], target[..., 3:], atol=1e-6)
    matched_gain(image, target, valid).sum().backward()
    assert torch.allclose(image.grad, (1 / gains).expand_as(image), rtol=1e-5)  # the gain is not differentiated


def test_with_matched_gain_an_exposure_jump_is_no_photometric_error():
    target, src_a, src_b = frames()
    ones = torch.ones(1, 1, 8, 10)
    brighter = target * torch.tensor([1.65, 1.6, 1.7]).view(1, 3, 1, 1)  # a glitch frame, perfectly warped
    plain, _ = min_reprojection_error([brighter], [ones], [src_a], target)
    matched, automask = min_reprojection_error([brighter], [ones], [src_a], target, match_gain=True)
    assert plain.mean() > 0.05 and matched.abs().max() < 1e-5 and automask.eq(1).all()
    loss = min_reprojection_loss([brighter], [ones], [src_a], target, match_gain=True)
    assert loss.item() == pytest.approx(matched.mean().item(), abs=1e-7)


def test_bad_lists_are_reported():
    target, src_a, _ = frames()
    with pytest.raises(ValueError, match=r"^warped, valid, sources: expected equally long non-empty lists"):
        min_reprojection_error([target], [], [src_a], target)
    with pytest.raises(ValueError, match=r"^shape of valid\[0\] must agree"):
        min_reprojection_error([target], [torch.ones(1, 3, 8, 10)], [src_a], target)
