"""Mean intersection over union from a confusion matrix (paper, appendix "Evaluation Metrics").

The confusion matrix is accumulated over every labelled pixel of the split and the IoU of each class is computed once
at the end, ``IoU_k = TP_k / (TP_k + FP_k + FN_k)`` (Everingham et al., "The PASCAL Visual Object Classes
Challenge", IJCV 2010), which is how the Cityscapes benchmark scores mIoU. A class that occurs neither in the targets
nor in the predictions has no IoU and is left out of the mean.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from filterkit.geometry.shapes import check_same, check_shape


def confusion_matrix(pred: Tensor, target: Tensor, num_classes: int, ignore_index: int = 255,
                     valid: Tensor | None = None) -> Tensor:
    """Counts pixels per (target class, predicted class).

    Args:
        pred: ``(B, H, W)`` integer predicted classes.
        target: ``(B, H, W)`` integer reference classes; pixels equal to ``ignore_index`` are not counted.
        num_classes: number of classes ``K``; pixels whose target or prediction lies outside ``[0, K)`` are not
            counted either (an ignored prediction, e.g. a label warped from outside the image).
        ignore_index: target value of pixels that are not evaluated.
        valid: optional ``(B, H, W)`` bool, False for pixels that are not counted.

    Returns:
        ``(K, K)`` int64, ``C[i, j]`` = number of pixels of target class ``i`` predicted as class ``j``.

    Example:
        >>> confusion_matrix(torch.tensor([[[0, 1, 1]]]), torch.tensor([[[0, 1, 0]]]), 2)
        tensor([[1, 1],
                [0, 1]])
    """
    b, h, w = check_shape("pred", pred, "B H W")
    tb, th, tw = check_shape("target", target, "B H W")
    check_same("pred and target shape", pred=(b, h, w), target=(tb, th, tw))
    pred, target = pred.long(), target.long()
    keep = (target != ignore_index) & (target >= 0) & (target < num_classes) & (pred >= 0) & (pred < num_classes)
    if valid is not None:
        check_same("valid and pred shape", valid=check_shape("valid", valid, "B H W"), pred=(b, h, w))
        keep &= valid.bool()
    index = target[keep] * num_classes + pred[keep]
    return torch.bincount(index, minlength=num_classes * num_classes).reshape(num_classes, num_classes).cpu()


def class_iou(confusion: Tensor) -> Tensor:
    """Per-class IoU of a confusion matrix.

    Args:
        confusion: ``(K, K)`` counts, rows are reference classes, columns predicted classes.

    Returns:
        ``(K,)`` float64 IoU, NaN for classes with an empty union (absent from both reference and prediction).
    """
    confusion = confusion.double()
    tp = confusion.diagonal()
    union = confusion.sum(0) + confusion.sum(1) - tp
    return torch.where(union > 0, tp / union.clamp(min=1), torch.full_like(tp, float("nan")))


def nan_to_none(values: Tensor) -> list[float | None]:
    """A float tensor as a JSON-ready list: NaN becomes None."""
    return [None if math.isnan(v) else float(v) for v in values.tolist()]


class MeanIoU:
    """Confusion-matrix mIoU and per-class IoU over a whole split.

    Args:
        num_classes: number of classes ``K`` (19 Cityscapes train ids).
        ignore_index: target value of pixels that are not evaluated.

    Example:
        >>> meter = MeanIoU(num_classes=2)
        >>> meter.update(torch.tensor([[[0, 1, 1, 1]]]), torch.tensor([[[0, 0, 1, 1]]]))
        >>> meter.compute()["miou"]  # IoU 1/2 for class 0, 2/3 for class 1
        0.5833333333333333
    """

    def __init__(self, num_classes: int = 19, ignore_index: int = 255):
        if num_classes < 1:
            raise ValueError(f"num_classes must be positive, got {num_classes}")
        self.num_classes, self.ignore_index = num_classes, ignore_index
        self.reset()

    def reset(self) -> None:
        """Forgets every pixel seen so far."""
        self.confusion = torch.zeros(self.num_classes, self.num_classes, dtype=torch.int64)

    @torch.no_grad()
    def update(self, pred: Tensor, target: Tensor) -> None:
        """Adds a batch of label maps.

        Args:
            pred: ``(B, H, W)`` integer predicted classes (e.g. ``logits.argmax(1)``).
            target: ``(B, H, W)`` integer ground-truth classes, ``ignore_index`` where unlabelled.

        Raises:
            ValueError: ``pred`` holds an id outside ``[0, K)``: a prediction names a class at every pixel, and a
                labelled pixel left without one would be missed by :func:`confusion_matrix`, not counted against
                its class as the Cityscapes benchmark counts it.
        """
        outside = pred[(pred < 0) | (pred >= self.num_classes)].unique()
        if outside.numel():
            raise ValueError(f"pred holds class ids {outside[:5].tolist()} outside [0, {self.num_classes}): mIoU "
                             "needs a class at every pixel (e.g. logits.argmax(1))")
        self.confusion += confusion_matrix(pred, target, self.num_classes, self.ignore_index)

    def compute(self) -> dict[str, float | list[float | None]]:
        """The scores so far.

        Returns:
            ``{"miou": mean over classes present, "iou": per-class IoU (None for absent classes),
            "pixel_accuracy": fraction of counted pixels predicted right}``; ``miou`` is NaN before any pixel.
        """
        iou = class_iou(self.confusion)
        present = ~iou.isnan()
        total = int(self.confusion.sum())
        return {
            "miou": float(iou[present].mean()) if present.any() else float("nan"),
            "iou": nan_to_none(iou),
            "pixel_accuracy": float(self.confusion.diagonal().sum() / total) if total else float("nan"),
        }
