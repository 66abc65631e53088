"""Temporal consistency regulariser of the last training stage (the paper's ``L_TC``, eq. 10).

``L_TC(S_filter, S_pred)`` pulls the segmentation decoded from the propagated scene state (the filter's
prediction of frame ``t`` from the past) and the segmentation predicted at ``t`` towards each other. We measure the
distance as ``KL(p_pred || p_propagated)`` with gradients into both (the paper's formulation stops none):

* through ``S_pred`` it makes the filter's output agree with what the past predicts, which is what temporal
  consistency is; with the prediction detached (the propagated branch learning alone), the synthetic filter's TC
  rose 1.8 points over the per-frame model instead of 5.5 (docs/results.md). ``L_Segm`` keeps the output accurate;
* soft targets rather than cross entropy to an argmax keep the uncertainty at class boundaries, the loss is 0
  exactly when the two distributions agree, and its gradient ``p_propagated - p_pred`` w.r.t. the propagated
  logits is bounded.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from filterkit.geometry.shapes import check_same, check_shape
from filterkit.losses.masked import masked_mean


def temporal_consistency_loss(
    logits_propagated: torch.Tensor, logits_pred: torch.Tensor, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """``KL(softmax(logits_pred) || softmax(logits_propagated))`` per pixel, averaged over valid pixels.

    Args:
        logits_propagated: ``(B, K, H, W)`` logits decoded from the propagated (ego- and object-warped) state.
        logits_pred: ``(B, K, H, W)`` logits of the prediction at the same frame.
        valid: optional ``(B, 1, H, W)`` mask where the propagated state is defined (e.g. not a forward-warp hole).

    Returns:
        Scalar loss, ``>= 0``; gradients reach both inputs.

    Example:
        >>> logits = torch.randn(1, 19, 4, 4)
        >>> float(temporal_consistency_loss(logits, logits))
        0.0
    """
    check_shape("logits_propagated", logits_propagated, "B K H W")
    check_shape("logits_pred", logits_pred, "B K H W")
    check_same("shape", logits_propagated=tuple(logits_propagated.shape), logits_pred=tuple(logits_pred.shape))
    log_p = F.log_softmax(logits_propagated, dim=1)
    log_q = F.log_softmax(logits_pred, dim=1)
    kl = F.kl_div(log_p, log_q, reduction="none", log_target=True).sum(1, keepdim=True)
    return masked_mean(kl, valid)
