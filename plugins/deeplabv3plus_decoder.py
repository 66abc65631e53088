"""DeepLabV3+ decoder (Chen et al., 2018): the state upsampled to stride 4, fused with the low-level skip.

``y = Conv1x1(Conv3x3(Conv3x3([up(s), Conv1x1(low)])))``: 1.3M parameters for 256 state channels, 64 low-level
channels and 19 classes (the paper's DeepLabV3+ table).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from pydantic import Field
from torch import Tensor, nn
from torchvision.ops import Conv2dNormActivation

from filterkit.filter.interfaces import FeatureInfo, SegmentationHead
from filterkit.registry import PluginArgs


class DeepLabV3PlusDecoder(SegmentationHead):
    """Decodes a stride-8 (or 16) state with a stride-4 skip into stride-4 logits."""

    class Args(PluginArgs):
        """Arguments of ``deeplabv3plus``.

        Attributes:
            low_level_channels: channels the skip is projected to (48 in DeepLabV3+).
            channels: channels of the two 3x3 fusion convolutions.
        """

        low_level_channels: int = Field(48, gt=0)
        channels: int = Field(256, gt=0)

    def __init__(self, args: Args, *, feature_info: FeatureInfo, num_classes: int):
        super().__init__()
        if not feature_info.skip_channels:
            raise ValueError("seg_head deeplabv3plus needs a low-level skip from the backbone (Features.skips); "
                             f"the backbone declares none: {feature_info}")
        self.low_level = Conv2dNormActivation(feature_info.skip_channels[0], args.low_level_channels, 1)
        self.fuse = nn.Sequential(
            Conv2dNormActivation(feature_info.channels + args.low_level_channels, args.channels, 3),
            Conv2dNormActivation(args.channels, args.channels, 3),
        )
        self.classifier = nn.Conv2d(args.channels, num_classes, 1)

    def forward(self, scene: Tensor, skips: tuple[Tensor, ...]) -> Tensor:
        low = self.low_level(skips[0])
        up = F.interpolate(scene, size=low.shape[-2:], mode="bilinear", align_corners=False)
        return self.classifier(self.fuse(torch.cat([up, low], dim=1)))
