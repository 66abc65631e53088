"""Predict step ``ego``: ego-motion compensation of the scene state (paper, "Depth Estimation and Ego-Motion
Compensation").

``D = D_depth(s)`` on the state grid, ``c_t, T_{t-1 -> t}`` from the ego-motion filter (eq. 6), and
``s_ego = F_fwd(s, D, T_{t-1 -> t}, K)`` (eq. 1 applied to the state): the forward warp that moves the static
scene's features to where the camera sees them now. By default the depth decoder runs only up to the state's own
stride; its finer levels are never computed here. That level must be trained: stage 1's view synthesis has to
include the state's stride (monodepth2's multi-scale loss). ``depth_stride`` instead takes a finer level and
average-pools its disparity to the state grid (``1 / D`` is affine in the disparity, so this averages inverse
depth).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch.nn.functional as F
from pydantic import Field
from torch import Tensor

from filterkit.filter.predict import Prediction, PredictResult, PredictStep
from filterkit.geometry import disp_to_depth, forward_warp, scale_intrinsics
from filterkit.registry import PluginArgs

if TYPE_CHECKING:
    from filterkit.filter.structured import StructuredFilter


class EgoCompensation(PredictStep):
    """``s_ego = F_fwd(s_{t-1}, D(s_{t-1}), T_{t-1 -> t}, K)``."""

    requires = ("depth_decoder", "pose_head")

    class Args(PluginArgs):
        """Arguments of ``ego``.

        Attributes:
            depth_stride: the depth decoder level the warp uses: None for the state's stride (the cheapest), or a
                finer one (e.g. 1) pooled to the state grid.
            fill_cracks: fill the one-pixel cracks of the forward warp (``filterkit.geometry.forward_warp``).
        """

        depth_stride: int | None = Field(None, gt=0)
        fill_cracks: bool = True

    def __init__(self, args: Args):
        super().__init__()
        self.depth_stride, self.fill_cracks = args.depth_stride, args.fill_cracks

    def forward(self, model: StructuredFilter, p: Prediction) -> PredictResult:
        stride = self.depth_stride or model.stride
        decoded = model.estimate_depth(p.scene, p.previous.features, strides=(stride,)).disp[stride]
        disp = disparity_on(decoded, p.scene.shape[-2:])
        D = disp_to_depth(disp, model.min_depth, model.max_depth)
        frame_disp = disparity_on(decoded, p.features.image_size)
        warp_depth = D if frame_disp is disp else disp_to_depth(frame_disp, model.min_depth, model.max_depth)
        ego = model.estimate_ego_motion(p.previous.features, p.features, p.camera)
        s_ego, valid = forward_warp(p.scene, D, ego.T, p.K, fill_cracks=self.fill_cracks)

        def move(x: Tensor) -> tuple[Tensor, Tensor]:
            """``F_fwd(x, D, T, K)`` on ``x``'s grid, with the disparity resampled to it and ``K`` scaled."""
            h, w = x.shape[-2:]
            depth = disp_to_depth(disparity_on(decoded, (h, w)), model.min_depth, model.max_depth)
            K = scale_intrinsics(p.K, w / p.scene.shape[-1], h / p.scene.shape[-2])
            return forward_warp(x, depth, ego.T, K, fill_cracks=self.fill_cracks)

        return PredictResult(s_ego, ego.camera, {
            "depth": D, "disp": disp, "warp_depth": warp_depth, "pose_vec": ego.vec, "pose": ego.T,
            "ego_warped": s_ego, "ego_valid": valid,
        }, move)


def disparity_on(disp: Tensor, size: tuple[int, int]) -> Tensor:
    """A disparity map on a grid of ``size``: average-pooled from a finer one (``1 / D`` is affine in the
    disparity, so this averages inverse depth), bilinearly upsampled from a coarser one."""
    if tuple(disp.shape[-2:]) == tuple(size):
        return disp
    if disp.shape[-1] > size[1]:
        return F.adaptive_avg_pool2d(disp, size)
    return F.interpolate(disp, size=size, mode="bilinear", align_corners=False)
