"""Depth from the depth decoder's disparity (paper eq. 11, appendix "Depth Decoder")."""

from __future__ import annotations

import torch


def disp_to_depth(disp: torch.Tensor, d_min: float, d_max: float) -> torch.Tensor:
    """Depth from the depth decoder's sigmoid output, by the paper's eq. 11 (appendix, "Depth Decoder").

    ``1 / D = 1 / D_min + (1 / D_max - 1 / D_min) * disp``: ``disp = 0`` gives ``D_min`` and ``disp = 1`` gives
    ``D_max``, and ``1 / D`` is affine in ``disp``. (monodepth2's ``disp_to_depth`` runs the other way,
    ``disp = 1`` at ``D_min``; the network learns either.) ``D_min = 0.1``, ``D_max = 100`` m for Cityscapes.

    Args:
        disp: sigmoid output in ``[0, 1]``, any shape (usually ``(B, 1, H, W)``).
        d_min: nearest depth, metres, ``> 0``.
        d_max: farthest depth, metres, ``> d_min``.

    Returns:
        Depth in metres, of ``disp``'s shape, float32 (or float64 for a float64 ``disp``): bfloat16 would hold too
        few far depths.

    Example:
        >>> disp_to_depth(torch.tensor([0.0, 1.0]), 0.1, 100.0)
        tensor([  0.1000, 100.0000])
    """
    if not 0 < d_min < d_max:
        raise ValueError(f"d_min, d_max: expected 0 < d_min < d_max, got d_min={d_min}, d_max={d_max}")
    if disp.dtype != torch.float64:
        disp = disp.float()
    return 1.0 / ((1.0 - disp) / d_min + disp / d_max)  # the same affine map, without cancellation at disp = 1
