"""Depth regularisation, the paper's ``L_Reg`` (eq. 4).

``L_Reg = |d_x d*| exp(-|d_x I|) + |d_y d*| exp(-|d_y I|)`` on the mean-normalised disparity ``d* = d / mean(d)``,
the edge-aware smoothness of Godard et al. 2017 as monodepth2 (``layers.get_smooth_loss``) computes it. The training
stages give it the inverse depth ``d = 1 / D``, as Godard et al. smooth it, not the decoder's sigmoid that the paper
calls a disparity (``train/objectives.py``, ``smoothness``).
"""

from __future__ import annotations

import torch

from filterkit.geometry.shapes import check_same, check_shape


def edge_aware_smoothness(disp: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness of the mean-normalised disparity (the paper's ``L_Reg``).

    Disparity gradients are penalised except where the image has edges: ``|d_x d*|`` is weighted by
    ``exp(-|d_x I|)`` with the image gradient averaged over colour channels, and likewise in y; each term is
    averaged over its pixels and the two are summed. Dividing by the mean disparity of each image makes the term
    blind to the scale of the disparity, which self-supervision does not fix.

    Args:
        disp: ``(B, 1, H, W)`` disparity, e.g. the inverse depth ``1 / D``.
        image: ``(B, C, H, W)`` image the disparity belongs to.

    Returns:
        Scalar loss.

    Example:
        >>> disp = torch.tensor([[[[1.0, 3.0], [1.0, 3.0]]]])  # mean 2: normalised [0.5, 1.5], x gradient 1
        >>> edge_aware_smoothness(disp, torch.zeros(1, 3, 2, 2))  # a flat image: no edge lowers the penalty
        tensor(1.)
    """
    B, _, H, W = check_shape("disp", disp, "B 1 H W")
    check_shape("image", image, "B C H W")
    check_same("batch size", disp=B, image=image.shape[0])
    check_same("size", disp=(H, W), image=tuple(image.shape[2:]))
    norm = disp / (disp.mean((2, 3), keepdim=True) + 1e-7)
    dx = (norm[..., :, 1:] - norm[..., :, :-1]).abs() * torch.exp(
        -(image[..., :, 1:] - image[..., :, :-1]).abs().mean(1, keepdim=True)
    )
    dy = (norm[..., 1:, :] - norm[..., :-1, :]).abs() * torch.exp(
        -(image[..., 1:, :] - image[..., :-1, :]).abs().mean(1, keepdim=True)
    )
    return dx.mean() + dy.mean()
