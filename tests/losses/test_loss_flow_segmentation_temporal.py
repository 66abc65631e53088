"""Flow distillation, segmentation cross entropy and the temporal consistency regulariser."""

import math

import pytest
import torch
import torch.nn.functional as F

from filterkit.losses import flow_distillation_loss, segmentation_loss, temporal_consistency_loss


def test_flow_distillation_is_the_l1_norm_averaged_over_valid_pixels():
    pred = torch.zeros(1, 2, 2, 2)
    target = torch.tensor([[[[1.0, -2.0], [9.0, 9.0]], [[3.0, 0.0], [9.0, 9.0]]]])
    valid = torch.tensor([[[[1.0, 1.0], [0.0, 0.0]]]])
    assert flow_distillation_loss(pred, target, valid).item() == pytest.approx((1 + 3 + 2 + 0) / 2)
    assert flow_distillation_loss(pred, target).item() == pytest.approx((4 + 2 + 18 + 18) / 4)


def test_flow_distillation_without_valid_pixels_is_zero_and_differentiable():
    pred = torch.rand(1, 2, 3, 3, requires_grad=True)
    loss = flow_distillation_loss(pred, torch.rand(1, 2, 3, 3), torch.zeros(1, 1, 3, 3, dtype=torch.bool))
    loss.backward()
    assert loss.item() == 0 and pred.grad.eq(0).all()


def test_motion_balanced_flow_distillation_weighs_moving_and_static_pixels_alike():
    pred = torch.zeros(1, 2, 2, 2, requires_grad=True)
    target = torch.tensor([[[[3.0, 0.1], [0.1, 9.0]], [[4.0, 0.0], [0.0, 9.0]]]])  # one moving pixel, |F| = 5
    valid = torch.tensor([[[[1.0, 1.0], [1.0, 0.0]]]])
    loss = flow_distillation_loss(pred, target, valid, moving_threshold=0.5)
    assert loss.item() == pytest.approx(7.0 + 0.1)  # (3 + 4) / 1 moving + (0.1 + 0.1) / 2 static
    assert flow_distillation_loss(pred, target, valid).item() == pytest.approx((7.0 + 0.2) / 3)
    loss.backward()
    assert pred.grad[0, :, 0, 0].tolist() == [-1.0, -1.0]  # the moving pixel: d|e| / 1 pixel
    assert pred.grad[0, 0, 0, 1].item() == pytest.approx(-0.5) and pred.grad[0, :, 1, 1].eq(0).all()
    still = torch.full_like(target, 0.1)  # nothing moves: the plain mean
    assert flow_distillation_loss(pred, still, moving_threshold=0.5).item() == pytest.approx(0.2)


def test_flow_distillation_checks_shapes():
    with pytest.raises(ValueError, match=r"^pred: expected shape \(B, 2, H, W\)"):
        flow_distillation_loss(torch.rand(1, 3, 2, 2), torch.rand(1, 2, 2, 2))
    with pytest.raises(ValueError, match=r"^shape of valid must agree"):
        flow_distillation_loss(torch.rand(1, 2, 2, 2), torch.rand(1, 2, 2, 2), torch.ones(1, 2, 2))
    with pytest.raises(ValueError, match=r"^shape of valid must agree"):
        flow_distillation_loss(torch.rand(1, 2, 2, 2), torch.rand(1, 2, 2, 2), torch.ones(1, 2, 2), 0.5)


def test_segmentation_loss_is_cross_entropy_ignoring_255():
    logits = torch.tensor([[[[2.0, 0.0, 1.0]], [[0.0, 0.0, 1.0]]]])
    labels = torch.tensor([[[0, 255, 1]]])
    expected = (math.log(1 + math.exp(-2)) + math.log(2)) / 2
    assert segmentation_loss(logits, labels).item() == pytest.approx(expected, abs=1e-6)
    logits, labels = torch.randn(2, 19, 5, 6), torch.randint(0, 19, (2, 1, 5, 6))
    labels[0, 0, :2] = 255
    torch.testing.assert_close(
        segmentation_loss(logits, labels), F.cross_entropy(logits, labels[:, 0], ignore_index=255)
    )


def test_segmentation_loss_of_an_unlabelled_batch_is_zero_not_nan():
    logits = torch.randn(1, 19, 2, 2, requires_grad=True)
    loss = segmentation_loss(logits, torch.full((1, 2, 2), 255))
    loss.backward()
    assert loss.item() == 0 and logits.grad.eq(0).all()


def test_segmentation_loss_reports_bad_labels():
    with pytest.raises(
        ValueError, match=r"^labels: expected class ids in \[0, 19\) or 255 \(ignored\), got \[19, 40\]"
    ):
        segmentation_loss(torch.randn(1, 19, 2, 2), torch.tensor([[[0, 19], [40, 255]]]))
    with pytest.raises(ValueError, match=r"^shape of logits \(B, H, W\) and labels must agree"):
        segmentation_loss(torch.randn(1, 19, 4, 4), torch.zeros(1, 2, 2, dtype=torch.long))
    with pytest.raises(ValueError, match=r"^labels: expected an integer tensor"):
        segmentation_loss(torch.randn(1, 19, 2, 2), torch.zeros(1, 2, 2))


def test_temporal_consistency_is_the_kl_divergence_with_gradients_into_both_segmentations():
    propagated = torch.tensor([[[[0.0]], [[0.0]]]], requires_grad=True)  # uniform: p = (1/2, 1/2)
    pred = torch.tensor([[[[math.log(3.0)]], [[0.0]]]], requires_grad=True)  # q = (3/4, 1/4)
    loss = temporal_consistency_loss(propagated, pred)
    expected = 0.75 * math.log(0.75 / 0.5) + 0.25 * math.log(0.25 / 0.5)
    assert loss.item() == pytest.approx(expected, abs=1e-6)
    loss.backward()
    torch.testing.assert_close(propagated.grad.flatten(), torch.tensor([0.5 - 0.75, 0.5 - 0.25]))
    # d/dz_pred of sum_k q_k (log q_k - log p_k) is q_i (log q_i - log p_i - KL): a pull towards p
    log_ratio = torch.tensor([math.log(0.75 / 0.5), math.log(0.25 / 0.5)])
    q = torch.tensor([0.75, 0.25])
    torch.testing.assert_close(pred.grad.flatten(), q * (log_ratio - expected))


def test_temporal_consistency_is_zero_on_agreement_and_counts_valid_pixels_only():
    logits = torch.randn(2, 19, 4, 5)
    assert temporal_consistency_loss(logits, logits).item() == 0
    other = logits.clone()
    other[..., :2] = torch.randn(2, 19, 4, 2)
    valid = torch.ones(2, 1, 4, 5)
    valid[..., :2] = 0
    assert temporal_consistency_loss(other, logits, valid).item() == pytest.approx(0.0, abs=1e-6)
    assert temporal_consistency_loss(other, logits).item() > 0
