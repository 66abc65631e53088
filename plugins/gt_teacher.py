"""Flow teacher ``ground_truth``: the flow the synthetic data knows exactly.

Clips carry forward flow ``F_i`` (frame ``i`` -> ``i+1``, at frame ``i``'s pixels) and its object-motion part
``R_i``. A teacher's flow is defined at the *target's* pixels and points into the source:

* source one frame after the target: ``F_target`` (or ``R_target``) is already that flow;
* source one frame before the target: the backward flow ``B`` at the target's pixels solves
  ``B(q) = -F_source(q + B(q))``, found by fixed-point iteration from ``-F_source`` (exact where the flow is
  smooth, a guess in occlusions); the object-motion part is ``-R_source(q + B(q))``;
* a source that a forward warp has moved (``source_warp``: the displacement of each of its frame's pixels, e.g. the
  filter's ego warp ``x^_t``): the flow of kind ``flow`` points into the warped source,
  :func:`~filterkit.geometry.flow_into_warped` (what RAFT between ``x^_t`` and ``x_t`` would give, paper eq. 5);
  kind ``residual_flow`` stays the object motion alone, the residual of the true camera motion.
"""

from __future__ import annotations

from typing import Literal

import torch
from pydantic import Field
from torch import Tensor

from filterkit.data.sample import Clip
from filterkit.errors import DataError
from filterkit.filter.interfaces import FlowTeacher
from filterkit.geometry import backward_warp, flow_into_warped, resize_flow
from filterkit.registry import PluginArgs


def invert_flow(flow: Tensor, iterations: int) -> Tensor:
    """Backward flow ``B`` of a forward flow ``F``: ``B(q) = -F(q + B(q))``, by fixed-point iteration.

    Args:
        flow: ``(B, 2, H, W)`` forward flow at the source's pixels.
        iterations: fixed-point iterations.

    Returns:
        ``(B, 2, H, W)`` flow at the target's pixels pointing into the source.
    """
    inverse = -flow
    for _ in range(iterations):
        inverse = -backward_warp(flow, inverse)[0]
    return inverse


class GroundTruthFlow(FlowTeacher):
    """Exact flow between consecutive frames of a clip with ground truth."""

    needs_clip = True

    class Args(PluginArgs):
        """Arguments of ``ground_truth``.

        Attributes:
            kind: ``flow`` (the optical flow into the source: the whole flow for the flow-only ablation, into the
                ego-warped frame the residual the ego warp leaves) or ``residual_flow`` (object motion alone,
                what the residual would be with exact depth and camera motion).
            inversion_iterations: fixed-point iterations of the flow inversion.
        """

        kind: Literal["flow", "residual_flow"] = "flow"
        inversion_iterations: int = Field(10, ge=0)

    def __init__(self, args: Args):
        super().__init__()
        self.kind, self.iterations = args.kind, args.inversion_iterations

    def missing_ground_truth(self, clip: Clip) -> str | None:
        if clip.flow is None or (self.kind == "residual_flow" and clip.residual_flow is None):
            what = "flow" if self.kind == "flow" else "flow and residual flow"
            return (f"flow teacher ground_truth ({self.kind}) needs clips with ground-truth {what}; this dataset "
                    "gives none (use opencv_dis or raft)")
        return None

    @torch.no_grad()
    def forward(self, source: Tensor, target: Tensor, *, clip: Clip, pair: tuple[int, int],
                source_warp: Tensor | None = None) -> Tensor:
        i, j = pair
        flow, residual = clip.flow, clip.residual_flow
        missing = self.missing_ground_truth(clip)
        if missing:
            raise DataError(missing)
        gap = set((clip.frame_ids[:, i] - clip.frame_ids[:, j]).tolist())
        if gap == {1}:  # source after target: the target's forward flow points into the source
            out = flow[:, j] if self.kind == "flow" else residual[:, j]
        elif gap == {-1}:
            out = invert_flow(flow[:, i], self.iterations)
            if self.kind == "residual_flow":
                out = -backward_warp(residual[:, i], out)[0]
        else:
            raise DataError(f"flow teacher ground_truth needs consecutive frames, got frame-id gaps {sorted(gap)} "
                            f"between clip frames {i} and {j}")
        out = resize_flow(out, tuple(target.shape[-2:]))
        if source_warp is not None and self.kind == "flow":
            out = flow_into_warped(out, source_warp)[0]
        return out

