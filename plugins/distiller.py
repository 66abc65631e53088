"""A cheap residual flow decoder: a two-level conv encoder-decoder that regresses the flow directly.

An alternative to :mod:`lite_raft` where its 12 correlation iterations cost too much (they dominate the paper's
inference time, appendix tables): ``concat(source, target)`` -> conv at the state grid -> conv at half of it ->
upsample, concat, conv -> 2-channel flow. The last convolution starts at zero, so an untrained decoder predicts no
motion and the object-motion step starts as the identity.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.ops import Conv2dNormActivation

from filterkit.filter.interfaces import FeatureInfo, FlowHead
from filterkit.registry import PluginArgs


class FlowDistiller(FlowHead):
    """``flow = D(concat(source, target))``; ``backward_warp(source, flow) ~ target``."""

    class Args(PluginArgs):
        """Arguments of ``distiller``.

        Attributes:
            channels: channels at the state grid and at half of it.
        """

        channels: tuple[int, int] = (64, 96)

    def __init__(self, args: Args, *, feature_info: FeatureInfo):
        super().__init__()
        fine, coarse = args.channels
        self.encode_fine = Conv2dNormActivation(2 * feature_info.channels, fine, 3)
        self.encode_coarse = nn.Sequential(Conv2dNormActivation(fine, coarse, 3, stride=2),
                                           Conv2dNormActivation(coarse, coarse, 3))
        self.decode = Conv2dNormActivation(fine + coarse, fine, 3)
        self.flow = nn.Conv2d(fine, 2, 3, padding=1)
        nn.init.zeros_(self.flow.weight)
        nn.init.zeros_(self.flow.bias)

    def forward(self, source: Tensor, target: Tensor) -> Tensor:
        fine = self.encode_fine(torch.cat([source, target], dim=1))
        coarse = F.interpolate(self.encode_coarse(fine), size=fine.shape[-2:], mode="bilinear", align_corners=False)
        return self.flow(self.decode(torch.cat([fine, coarse], dim=1)))
