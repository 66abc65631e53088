"""Distillation of object motion: the residual flow decoder learns to match RAFT (paper eq. ``flow loss``).

``L_Flow = || F_pred - F_RAFT ||_1``.
"""

from __future__ import annotations

import torch

from filterkit.geometry.shapes import check_same, check_shape
from filterkit.losses.masked import masked_mean


def flow_distillation_loss(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """L1 distance between the predicted residual flow and the teacher's flow (the paper's ``L_Flow``).

    Per pixel, the L1 norm of the flow difference ``|dx| + |dy|``; averaged over the valid pixels. (RAFT's own
    sequence loss averages over the two components as well, a factor of 2 below this.)

    Args:
        pred: ``(B, 2, H, W)`` predicted flow, pixels.
        target: ``(B, 2, H, W)`` teacher flow (e.g. RAFT between the ego-warped and the target frame), pixels.
        valid: optional ``(B, 1, H, W)`` mask of the pixels to count (e.g. the forward warp's validity).

    Returns:
        Scalar loss.

    Example:
        >>> pred, target = torch.zeros(1, 2, 2, 2), torch.ones(1, 2, 2, 2)
        >>> valid = torch.tensor([[[[1.0, 1.0], [0.0, 0.0]]]])
        >>> target[..., 1, :] = 10.0  # ignored rows
        >>> flow_distillation_loss(pred, target, valid)
        tensor(2.)
    """
    check_shape("pred", pred, "B 2 H W")
    check_shape("target", target, "B 2 H W")
    check_same("shape", pred=tuple(pred.shape), target=tuple(target.shape))
    return masked_mean((pred - target).abs().sum(1, keepdim=True), valid)
