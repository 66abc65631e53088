"""HRNetV2 segmentation head (Wang et al., 2020): two 1x1 convolutions over the concatenated branches.

``y = Conv1x1(ReLU(BN(Conv1x1(s))))``: 78.6K parameters for 270 channels and 19 classes (paper: 78.8K).
"""

from __future__ import annotations

from torch import Tensor, nn
from torchvision.ops import Conv2dNormActivation

from filterkit.filter.interfaces import FeatureInfo, SegmentationHead
from filterkit.registry import PluginArgs


class HRNetV2Head(SegmentationHead):
    """Logits at the state's stride."""

    class Args(PluginArgs):
        """``hrnetv2`` has no arguments: its width is the state's."""

    def __init__(self, args: Args, *, feature_info: FeatureInfo, num_classes: int):
        super().__init__()
        self.head = nn.Sequential(
            Conv2dNormActivation(feature_info.channels, feature_info.channels, 1),
            nn.Conv2d(feature_info.channels, num_classes, 1),
        )

    def forward(self, scene: Tensor, skips: tuple[Tensor, ...]) -> Tensor:
        return self.head(scene)
