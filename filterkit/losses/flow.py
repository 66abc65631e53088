"""Distillation of object motion: the residual flow decoder learns to match RAFT (paper eq. 5).

``L_Flow = || F_pred - F_RAFT ||_1``, averaged over the valid pixels (the paper's), or motion-balanced: the mean over
the pixels whose teacher flow exceeds a threshold plus the mean over the others, so that moving objects, a small
part of the image, weigh as much as the static scene (docs/results.md).
"""

from __future__ import annotations

import torch

from filterkit.geometry.shapes import check_same, check_shape
from filterkit.losses.masked import masked_mean


def flow_distillation_loss(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor | None = None,
                           moving_threshold: float | None = None) -> torch.Tensor:
    """L1 distance between the predicted residual flow and the teacher's flow (the paper's ``L_Flow``).

    Per pixel, the L1 norm of the flow difference ``|dx| + |dy|``; averaged over the valid pixels. (RAFT's own
    sequence loss averages over the two components as well, a factor of 2 below this.) With ``moving_threshold``
    the loss is motion-balanced: ``mean_{moving} + mean_{static}``, a valid pixel being moving where the teacher's
    flow is longer than the threshold; a batch without moving (or without static) pixels gives that mean as 0.

    Args:
        pred: ``(B, 2, H, W)`` predicted flow, pixels.
        target: ``(B, 2, H, W)`` teacher flow (e.g. RAFT between the ego-warped and the target frame), pixels.
        valid: optional ``(B, 1, H, W)`` mask of the pixels to count (e.g. the forward warp's validity).
        moving_threshold: teacher flow length (pixels) above which a pixel counts as moving; None: plain mean.

    Returns:
        Scalar loss.

    Example:
        >>> pred, target = torch.zeros(1, 2, 2, 2), torch.ones(1, 2, 2, 2)
        >>> valid = torch.tensor([[[[1.0, 1.0], [0.0, 0.0]]]])
        >>> target[..., 1, :] = 10.0  # ignored rows
        >>> flow_distillation_loss(pred, target, valid)
        tensor(2.)
        >>> target[..., 0, 1] = 0.0  # one moving and one static valid pixel: 2 / 1 + 0 / 1
        >>> flow_distillation_loss(pred, target, valid, moving_threshold=0.5)
        tensor(2.)
    """
    check_shape("pred", pred, "B 2 H W")
    check_shape("target", target, "B 2 H W")
    check_same("shape", pred=tuple(pred.shape), target=tuple(target.shape))
    error = (pred - target).abs().sum(1, keepdim=True)
    if moving_threshold is None:
        return masked_mean(error, valid)
    if valid is None:
        valid = torch.ones_like(error)
    check_same("shape of valid", expected=tuple(error.shape), valid=tuple(valid.shape))
    valid = valid.to(error.dtype)
    moving = (target.norm(dim=1, keepdim=True) > moving_threshold).to(error.dtype) * valid
    return masked_mean(error, moving) + masked_mean(error, valid - moving)
