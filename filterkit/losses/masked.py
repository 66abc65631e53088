"""Averaging a per-pixel loss over the pixels where it is defined."""

from __future__ import annotations

import torch

from filterkit.geometry.shapes import check_same


def masked_mean(value: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
    """Mean of a per-pixel loss over the pixels where it is defined.

    Args:
        value: ``(B, 1, H, W)`` per-pixel loss, finite.
        valid: ``(B, 1, H, W)`` mask (bool, or float weights in ``[0, 1]``), or None to average over all pixels.

    Returns:
        Scalar ``sum(value * valid) / sum(valid)``; 0, still connected to the graph, when no pixel is valid.

    Example:
        >>> masked_mean(torch.tensor([[[[1.0, 3.0]]]]), torch.tensor([[[[True, False]]]]))
        tensor(1.)
    """
    if valid is None:
        return value.mean()
    check_same("shape of valid", expected=tuple(value.shape), valid=tuple(valid.shape))
    valid = valid.to(value.dtype)
    return (value * valid).sum() / valid.sum().clamp(min=1.0)
