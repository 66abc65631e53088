"""Photometric loss of the self-supervised depth and ego-motion learning (paper eq. 3, in eq. 2).

``L_Photo = alpha / 2 (1 - SSIM(I_ego, I_t)) + (1 - alpha) |I_ego - I_t|_1``, with monodepth2's SSIM, auto-masking
and per-pixel minimum over source frames (Godard et al. 2019, ``layers.py`` and ``trainer.py`` of monodepth2).
Optionally each source is first scaled per colour channel to the target's mean (:func:`matched_gain`), which undoes
the exposure and white-balance changes of an auto-exposure camera between frames.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

from filterkit.geometry.shapes import check_same, check_shape

_C1 = 0.01**2
_C2 = 0.03**2


def _box_mean_3x3(x: torch.Tensor) -> torch.Tensor:
    """``(B, C, H, W)`` mean of each pixel's 3x3 window, reflection-padded: monodepth2's
    ``AvgPool2d(3, 1)`` after ``ReflectionPad2d(1)``.

    A depthwise convolution with a constant kernel, not ``avg_pool2d``: on the CPU it is 2.6-4.2x faster with the
    backward pass (docs/geometry.md, ``benchmarks/photometric_speed.py``).
    """
    C = x.shape[1]
    kernel = x.new_full((C, 1, 3, 3), 1.0 / 9.0)
    return F.conv2d(F.pad(x, (1, 1, 1, 1), mode="reflect"), kernel, groups=C)


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Structural similarity map of two images, as monodepth2 computes it.

    Local statistics over a 3x3 mean window with reflection padding, ``C1 = 0.01^2``, ``C2 = 0.03^2`` (images in
    ``[0, 1]``): ``SSIM = (2 mu_x mu_y + C1)(2 s_xy + C2) / ((mu_x^2 + mu_y^2 + C1)(s_x^2 + s_y^2 + C2))``, clamped to
    ``[-1, 1]`` (monodepth2 clamps ``(1 - SSIM) / 2`` to ``[0, 1]``). kornia's ``ssim`` uses a Gaussian window
    instead; the two agree where the window does not matter (tested).

    Args:
        x: ``(B, C, H, W)`` image.
        y: ``(B, C, H, W)`` image.

    Returns:
        ``(B, C, H, W)`` SSIM per pixel and channel, 1 where the images agree.

    Example:
        >>> x = torch.rand(1, 3, 4, 4)
        >>> torch.allclose(ssim(x, x), torch.ones(1, 3, 4, 4))
        True
    """
    C = check_shape("x", x, "B C H W")[1]
    check_shape("y", y, "B C H W")
    check_same("shape", x=tuple(x.shape), y=tuple(y.shape))
    moments = _box_mean_3x3(torch.cat((x, y, x * x, y * y, x * y), 1))
    mu_x, mu_y, xx, yy, xy = moments.split(C, dim=1)
    mu_xy = mu_x * mu_y
    var_x, var_y, cov = xx - mu_x * mu_x, yy - mu_y * mu_y, xy - mu_xy
    num = (2 * mu_xy + _C1) * (2 * cov + _C2)
    den = (mu_x * mu_x + mu_y * mu_y + _C1) * (var_x + var_y + _C2)
    return (num / den).clamp(-1.0, 1.0)


def photometric_error(pred: torch.Tensor, target: torch.Tensor, alpha: float = 0.85) -> torch.Tensor:
    """Per-pixel photometric error ``alpha / 2 (1 - SSIM) + (1 - alpha) |pred - target|``, mean over channels.

    The paper's ``L_Photo`` (eq. 3) before averaging over pixels.

    Args:
        pred: ``(B, C, H, W)`` synthesised image (e.g. the ego-warped frame).
        target: ``(B, C, H, W)`` real image.
        alpha: weight of the SSIM term.

    Returns:
        ``(B, 1, H, W)`` error.

    Example:
        >>> photometric_error(torch.zeros(1, 3, 2, 2), torch.full((1, 3, 2, 2), 0.5), alpha=0.0)[0, 0]
        tensor([[0.5000, 0.5000],
                [0.5000, 0.5000]])
    """
    l1 = (pred - target).abs().mean(1, keepdim=True)
    return alpha / 2 * (1 - ssim(pred, target)).mean(1, keepdim=True) + (1 - alpha) * l1


def matched_gain(image: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """``image`` times a gain per image and colour channel that gives it ``target``'s mean over the ``valid`` pixels.

    The gain ``sum(valid target) / sum(valid image)`` is a constant of the loss (detached): the loss compares the
    images after one closed-form brightness correction, as direct methods with per-frame affine brightness do
    (Engel et al., "Direct Sparse Odometry", 2018), without the offset.

    Args:
        image: ``(B, C, H, W)``, e.g. a warped source frame.
        target: ``(B, C, H, W)``.
        valid: ``(B, 1, H, W)`` weights of the pixels that count (1 where the warp is defined).

    Example:
        >>> x = torch.rand(1, 3, 4, 4)
        >>> torch.allclose(matched_gain(0.5 * x, x, torch.ones(1, 1, 4, 4)), x)
        True
    """
    with torch.no_grad():
        gain = (target * valid).sum((2, 3), keepdim=True) / (image * valid).sum((2, 3), keepdim=True).clamp_min(1e-6)
    return image * gain


def min_reprojection_error(
    warped: Sequence[torch.Tensor],
    valid: Sequence[torch.Tensor],
    sources: Sequence[torch.Tensor],
    target: torch.Tensor,
    alpha: float = 0.85,
    tie_noise: float = 1e-5,
    match_gain: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pixel minimum photometric error over source frames, with monodepth2's auto-masking.

    Each source frame warped into the target competes with every unwarped source frame (the identity
    reprojection, plus ``tie_noise`` times Gaussian noise from the global RNG to break ties), and each pixel keeps
    the smallest error. Where an unwarped source wins, the pixel is static or moves with the camera and gives
    depth and pose no gradient (auto-masking).

    Holes of the forward warp never count as a zero error: their error is ``inf``, so they cannot win the minimum.
    A hole also spoils SSIM's 3x3 window, so each pixel within one pixel of a hole counts as one too.

    With ``match_gain`` every source, warped or not, is compared after :func:`matched_gain` to the target (a warped
    one over the pixels its warp covers), so that a change of exposure between frames is no photometric error.

    Args:
        warped: ``S`` source frames warped into the target, each ``(B, 3, H, W)``.
        valid: their validity masks, each ``(B, 1, H, W)`` (1 where the warp is defined).
        sources: the ``S`` source frames unwarped, each ``(B, 3, H, W)``.
        target: ``(B, 3, H, W)`` target frame.
        alpha: SSIM weight of :func:`photometric_error`.
        tie_noise: standard deviation of the noise added to the identity errors.
        match_gain: scale each source per colour channel to the target's mean first.

    Returns:
        ``error`` ``(B, 1, H, W)``, the per-pixel minimum (finite), and ``automask`` ``(B, 1, H, W)``, 1.0 where a
        warped source gave the minimum (the pixel trains depth and pose), 0.0 where an unwarped one did.
    """
    if not (len(warped) == len(valid) == len(sources) >= 1):
        raise ValueError(
            f"warped, valid, sources: expected equally long non-empty lists, got lengths "
            f"{len(warped)}, {len(valid)}, {len(sources)}"
        )
    B, C, H, W = check_shape("target", target, "B C H W")
    for i, (w, v, s) in enumerate(zip(warped, valid, sources)):
        check_same(f"shape of target and warped[{i}]", target=(B, C, H, W), **{f"warped[{i}]": tuple(w.shape)})
        check_same(f"shape of target and sources[{i}]", target=(B, C, H, W), **{f"sources[{i}]": tuple(s.shape)})
        check_same(f"shape of valid[{i}]", expected=(B, 1, H, W), **{f"valid[{i}]": tuple(v.shape)})
    if match_gain:
        whole = torch.ones_like(target[:, :1])
        sources = [matched_gain(s, target, whole) for s in sources]
        warped = [matched_gain(w, target, v.to(target.dtype)) for w, v in zip(warped, valid)]
    identity = torch.cat([photometric_error(s, target, alpha) for s in sources], 1)
    identity = identity + tie_noise * torch.randn_like(identity)
    reprojection = []
    for w, v in zip(warped, valid):
        inside = 1 - F.max_pool2d(1 - v.to(target.dtype), 3, stride=1, padding=1)  # 3x3 erosion of the valid area
        reprojection.append(photometric_error(w, target, alpha).masked_fill(inside < 0.5, torch.inf))
    error, winner = torch.cat((identity, *reprojection), 1).min(1, keepdim=True)
    return error, (winner >= len(sources)).to(target.dtype)


def min_reprojection_loss(
    warped: Sequence[torch.Tensor],
    valid: Sequence[torch.Tensor],
    sources: Sequence[torch.Tensor],
    target: torch.Tensor,
    alpha: float = 0.85,
    match_gain: bool = False,
) -> torch.Tensor:
    """The paper's ``L_Photo`` over a target frame and its source frames: the mean of
    :func:`min_reprojection_error` over all pixels, as monodepth2 averages it.

    Args:
        warped: ``S`` source frames warped into the target, each ``(B, 3, H, W)``.
        valid: their validity masks, each ``(B, 1, H, W)``.
        sources: the ``S`` source frames unwarped, each ``(B, 3, H, W)``.
        target: ``(B, 3, H, W)`` target frame.
        alpha: SSIM weight.
        match_gain: scale each source per colour channel to the target's mean first (:func:`matched_gain`).

    Returns:
        Scalar loss.
    """
    error, _ = min_reprojection_error(warped, valid, sources, target, alpha, match_gain=match_gain)
    return error.mean()
