"""Predict step ``object``: object-motion compensation (paper, "Residual Flow Estimation and Object Motion
Compensation").

``Delta_t = D_flow(s_ego, h_t)`` and ``s_full = warp(s_ego, Delta_t)`` with bilinear sampling: moves the features of
independently moving objects and corrects residual misalignment of the ego warp. A flow head that reads pixels
(``FlowHead.reads_pixels``) compares the frames instead, ``Delta_t = D_flow(x^_t, x_t)`` with ``x^_t`` the previous
frame moved by the ego step (eq. 5's images, without gradient). Its flow stays on the head's own grid (``L_Flow``
and the evaluation read it there) and is resized to the grid of whatever it moves: the state, the decoder's skip.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

from filterkit.filter.contracts import PluginOutputError
from filterkit.filter.predict import Prediction, PredictResult, PredictStep
from filterkit.geometry import backward_warp, resize_flow
from filterkit.registry import PluginArgs

if TYPE_CHECKING:
    from filterkit.filter.structured import StructuredFilter


class ObjectCompensation(PredictStep):
    """``s_full = warp(s, D_flow(s, h_t))``."""

    requires = ("residual_flow_decoder",)

    class Args(PluginArgs):
        """``object`` has no arguments."""

    def __init__(self, args: Args):
        super().__init__()

    def flow_source(self, p: Prediction) -> Tensor:
        """What the flow decoder compares with ``h_t``: the state as the previous steps left it (``s_ego``)."""
        return p.scene

    def forward(self, model: StructuredFilter, p: Prediction) -> PredictResult:
        if model.residual_flow_decoder.reads_pixels:  # present: `requires`
            if p.previous.features.image is None or p.features.image is None:
                raise PluginOutputError("model.flow_head reads pixels and needs the frames (Features.image, set by "
                                        "StructuredFilter.encode)")
            # frames are measurements: the decoder learns from L_Flow alone, and no gradient reaches the depth and
            # pose that moved x^_t through it (the teacher's x^_t is detached alike)
            with torch.no_grad():
                source, covered = p.moved(p.previous.features.image)
            target = p.features.image
            seen = {"flow_source": source, "flow_source_valid": covered}  # what the teacher of eq. 5 compares
        else:
            source, target, seen = self.flow_source(p), p.features.h, {}
        flow = model.estimate_residual_flow(source, target)

        def move(x: Tensor) -> tuple[Tensor, Tensor]:
            return backward_warp(x, resize_flow(flow, tuple(x.shape[-2:])))

        s_full, valid = move(p.scene)
        return PredictResult(s_full, None, {"residual_flow": flow, "object_warped": s_full, "object_valid": valid,
                                            **seen}, move)
