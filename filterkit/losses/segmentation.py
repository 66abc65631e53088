"""Semantic segmentation loss: cross entropy over Cityscapes train ids (the paper's ``L_Segm``)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from filterkit.geometry.shapes import check_same, check_shape


def segmentation_loss(logits: torch.Tensor, labels: torch.Tensor, ignore_index: int = 255) -> torch.Tensor:
    """Cross entropy of per-pixel class logits against labels, averaged over the labelled pixels.

    Args:
        logits: ``(B, K, H, W)`` class scores at the labels' resolution (upsample the decoder's output first).
        labels: ``(B, H, W)`` or ``(B, 1, H, W)`` integer class ids in ``[0, K)``, or ``ignore_index``.
        ignore_index: label of unlabelled pixels (255 in Cityscapes train ids).

    Returns:
        Scalar loss; 0 (connected to the graph) when every pixel is ignored, where ``F.cross_entropy`` gives NaN.

    Raises:
        ValueError: on shape mismatches or labels outside ``[0, K)`` other than ``ignore_index``.

    Example:
        >>> logits = torch.tensor([[[[2.0, 0.0]], [[0.0, 0.0]]]])  # 2 classes, 1x2 pixels
        >>> segmentation_loss(logits, torch.tensor([[[0, 255]]]))  # -log softmax(2, 0)[0] = log(1 + e^-2)
        tensor(0.1269)
    """
    B, K, H, W = check_shape("logits", logits, "B K H W")
    if labels.dim() == 4:
        labels = labels.squeeze(1)
    check_shape("labels", labels, "B H W")
    check_same("shape of logits (B, H, W) and labels", logits=(B, H, W), labels=tuple(labels.shape))
    if labels.is_floating_point():
        raise ValueError(f"labels: expected an integer tensor of class ids, got {labels.dtype}")
    labels = labels.long()
    labelled = labels != ignore_index
    bad = labelled & ((labels < 0) | (labels >= K))
    if bad.any():
        raise ValueError(
            f"labels: expected class ids in [0, {K}) or {ignore_index} (ignored), "
            f"got {sorted(labels[bad].unique().tolist())[:10]}"
        )
    if not labelled.any():
        return logits.sum() * 0.0
    return F.cross_entropy(logits, labels, ignore_index=ignore_index)
