"""Predict step ``flow``: the flow-only ablation (paper, table "filter designs"; Gadde et al., 2017).

Optical flow between the previous and the current features, ``F = D_flow(h_{t-1}, h_t)``, and
``s_pred = warp(s_{t-1}, F)``: no depth, no camera motion. The flow is reported as ``residual_flow`` (nothing is
compensated before it, so the residual is the whole flow).
"""

from __future__ import annotations

from torch import Tensor

from filterkit.filter.predict import Prediction

from .object_step import ObjectCompensation


class FlowCompensation(ObjectCompensation):
    """``s_pred = warp(s_{t-1}, D_flow(h_{t-1}, h_t))``."""

    class Args(ObjectCompensation.Args):
        """``flow`` has no arguments."""

    def flow_source(self, p: Prediction) -> Tensor:
        """``h_{t-1}``: the flow is that between two frames' features."""
        return p.previous.features.h
