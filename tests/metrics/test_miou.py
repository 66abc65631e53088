"""MeanIoU against hand-computed confusion matrices."""

import math

import pytest
import torch

from filterkit.metrics import MeanIoU, class_iou, confusion_matrix

TARGET = torch.tensor([[[0, 0, 1], [1, 2, 255]]])
PRED = torch.tensor([[[0, 1, 1], [1, 1, 0]]])


def test_confusion_matrix_by_hand():
    # pixels (target -> pred): 0->0, 0->1, 1->1, 1->1, 2->1; the last pixel is ignored
    expected = torch.tensor([[1, 1, 0, 0], [0, 2, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0]])
    assert torch.equal(confusion_matrix(PRED, TARGET, 4), expected)


def test_class_iou_and_mean_by_hand():
    meter = MeanIoU(num_classes=4)
    meter.update(PRED, TARGET)
    result = meter.compute()
    # IoU_0 = 1 / (2 + 1 - 1), IoU_1 = 2 / (2 + 4 - 2), IoU_2 = 0 / (1 + 0 - 0), class 3 absent
    assert result["iou"] == [0.5, 0.5, 0.0, None]
    assert result["miou"] == pytest.approx(1 / 3)
    assert result["pixel_accuracy"] == pytest.approx(3 / 5)


def test_updates_pool_pixels_rather_than_averaging_batches():
    meter = MeanIoU(num_classes=2)
    meter.update(torch.tensor([[[0, 0, 0, 0]]]), torch.tensor([[[0, 0, 0, 0]]]))  # alone: mIoU 1
    meter.update(torch.tensor([[[0, 1]]]), torch.tensor([[[1, 1]]]))  # alone: IoU_0 0, IoU_1 1/2
    # pooled: class 0 tp 4, fp 1 -> 4/5; class 1 tp 1, fn 1 -> 1/2
    assert meter.compute()["miou"] == pytest.approx((4 / 5 + 1 / 2) / 2)


def test_out_of_range_predictions_are_not_counted():
    confusion = confusion_matrix(torch.tensor([[[0, 7]]]), torch.tensor([[[0, 1]]]), 2)
    assert confusion.sum() == 1


def test_a_class_only_predicted_counts_with_an_iou_of_zero():
    meter = MeanIoU(num_classes=3)
    meter.update(torch.tensor([[[0, 1]]]), torch.tensor([[[0, 0]]]))  # class 1 is never in the labels
    assert meter.compute()["iou"] == [0.5, 0.0, None] and meter.compute()["miou"] == pytest.approx(0.25)


def test_a_prediction_without_a_class_is_refused_by_the_meter():
    with pytest.raises(ValueError, match=r"pred holds class ids \[-1, 255\] outside \[0, 2\): mIoU needs a class"):
        MeanIoU(num_classes=2).update(torch.tensor([[[0, 255, -1, 1]]]), torch.tensor([[[0, 0, 0, 1]]]))


def test_reset_and_empty():
    meter = MeanIoU(num_classes=3)
    meter.update(PRED, TARGET)
    meter.reset()
    assert math.isnan(meter.compute()["miou"])
    assert torch.isnan(class_iou(torch.zeros(2, 2))).all()


def test_shape_mismatch_names_the_tensors():
    with pytest.raises(ValueError, match="pred and target shape"):
        MeanIoU(3).update(PRED, TARGET[:, :1])
    with pytest.raises(ValueError, match="pred: expected shape"):
        MeanIoU(3).update(PRED[0], TARGET[0])
    with pytest.raises(ValueError, match="valid and pred shape"):
        confusion_matrix(PRED, TARGET, 3, valid=torch.ones(PRED.shape[0], 1, 1, dtype=torch.bool))
