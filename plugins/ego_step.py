"""Predict step ``ego``: ego-motion compensation of the scene state (paper, "Depth Estimation and Ego-Motion
Compensation").

``D = D_depth(s)`` at the state's stride, ``c_t, T_{t-1 -> t}`` from the ego-motion filter (eq. 6), and
``s_ego = F_fwd(s, D, T_{t-1 -> t}, K)`` (eq. 1 applied to the state): the forward warp that moves the static
scene's features to where the camera sees them now. Only the state-stride disparity is computed; the finer levels
of the depth decoder are never run here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from filterkit.filter.predict import Prediction, PredictResult, PredictStep
from filterkit.geometry import forward_warp
from filterkit.registry import PluginArgs

if TYPE_CHECKING:
    from filterkit.filter.structured import StructuredFilter


class EgoCompensation(PredictStep):
    """``s_ego = F_fwd(s_{t-1}, D(s_{t-1}), T_{t-1 -> t}, K)``."""

    requires = ("depth_decoder", "pose_head")

    class Args(PluginArgs):
        """Arguments of ``ego``.

        Attributes:
            fill_cracks: fill the one-pixel cracks of the forward warp (``filterkit.geometry.forward_warp``).
        """

        fill_cracks: bool = True

    def __init__(self, args: Args):
        super().__init__()
        self.fill_cracks = args.fill_cracks

    def forward(self, model: StructuredFilter, p: Prediction) -> PredictResult:
        depth = model.estimate_depth(p.scene, strides=(model.stride,))
        ego = model.estimate_ego_motion(p.previous.features.h, p.features.h, p.camera)
        D = depth.depth[model.stride]
        s_ego, valid = forward_warp(p.scene, D, ego.T, p.K, fill_cracks=self.fill_cracks)
        return PredictResult(s_ego, ego.camera, {
            "depth": D, "disp": depth.disp[model.stride], "pose_vec": ego.vec, "pose": ego.T,
            "ego_warped": s_ego, "ego_valid": valid,
        })
