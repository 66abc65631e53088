"""DeepLabV3+ encoder: a timm backbone at output stride 8 with torchvision's ASPP (Chen et al., 2018).

The paper's small variant (appendix "Image Encoder & Segmentation Decoder"): ResNet18 with dilated last stages, so
its stride-32 features stay at stride 8, followed by atrous spatial pyramid pooling. ``h_t`` is the ASPP output
(256 channels at stride 8 for ResNet18, 15.3M parameters with the ASPP); the stride-4 features are the skip of the
DeepLabV3+ decoder. Any timm model that supports ``output_stride`` works (``resnet10t`` for the synthetic recipes).
``extra_skip_indices`` passes further levels after it, e.g. the stride-2 stem for a U-Net depth decoder
(``depth_head.args.skips``), which on a coarse state grid needs the finer features to draw object edges.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, PositiveInt
from torch import Tensor, nn
from torchvision.models.segmentation.deeplabv3 import ASPP

from filterkit.filter.interfaces import FeatureInfo, ImageEncoder
from filterkit.filter.state import Features
from filterkit.registry import PluginArgs

from ._timm import TimmModel, create_features, output_positions


class DeepLabV3PlusEncoder(ImageEncoder):
    """``h = ASPP(backbone(x))`` at output stride 8 or 16; skips: the stride-4 features, then any extra levels."""

    class Args(PluginArgs):
        """Arguments of ``deeplabv3plus``.

        Attributes:
            model: timm backbone name.
            output_stride: stride of ``h`` (the backbone's last stages are dilated).
            out_index: the timm feature level that feeds the ASPP (-1: the last one).
            low_level_index: the timm feature level of the decoder's skip (1: stride 4 for ResNets), ``skips[0]``.
            extra_skip_indices: further timm levels passed as ``skips[1:]`` (0: stride 2 for ResNets), for
                decoders that read them; the segmentation decoder reads ``skips[0]`` only.
            aspp_channels: channels of the ASPP, hence of ``h`` and of the scene state.
            atrous_rates: ASPP dilation rates (12, 24, 36 at output stride 8; 6, 12, 18 at 16).
            aspp_dropout: dropout after the ASPP's projection, in training: torchvision's 0.5 (the paper gives
                none); DeepLabV3+'s own is 0.1. It drops parts of ``h_t``, which every decoder reads; on the
                synthetic scenes 0.1 learned worse depth, pose and segmentation (docs/results.md).
            weights: local timm weights file of ``model`` (ImageNet, as in the paper), or None.
        """

        model: TimmModel = "resnet18"
        output_stride: Literal[8, 16] = 8
        out_index: int = -1
        low_level_index: int = 1
        extra_skip_indices: tuple[int, ...] = ()
        aspp_channels: int = Field(256, gt=0)
        atrous_rates: tuple[PositiveInt, PositiveInt, PositiveInt] = (12, 24, 36)
        aspp_dropout: float = Field(0.5, ge=0.0, lt=1.0)
        weights: Path | None = None

    def __init__(self, args: Args):
        super().__init__()
        levels = (args.low_level_index, *args.extra_skip_indices, args.out_index)
        self.backbone = create_features(args.model, args.weights, field="model.backbone.args.weights",
                                        out_indices=levels, output_stride=args.output_stride)
        info = self.backbone.feature_info  # its channels and strides follow ``levels``; the outputs, the network
        self._positions = output_positions(self.backbone, levels, "deeplabv3plus (low_level_index, "
                                                                  "extra_skip_indices, out_index)")
        *skip_channels, channels = info.channels()
        *skip_strides, stride = info.reduction()
        self.aspp = ASPP(channels, list(args.atrous_rates), args.aspp_channels)
        self.aspp.project[-1] = nn.Dropout(args.aspp_dropout)  # torchvision's is nn.Dropout(0.5)
        self.feature_info = FeatureInfo(args.aspp_channels, stride, tuple(skip_channels), tuple(skip_strides))

    def forward(self, images: Tensor) -> Features:
        outputs = self.backbone(images)
        *skips, deep = (outputs[p] for p in self._positions)
        return Features(h=self.aspp(deep), skips=tuple(skips))
