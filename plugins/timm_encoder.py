"""Any timm model as an image encoder: one ``features_only`` level as ``h_t``, optionally projected.

For backbones without a neck (a tiny model for a CPU demo, a third-party timm model). ``h_t`` is the feature level
``out_index``; ``channels`` adds a 1x1 convolution + BN + ReLU that sets the state's channel count.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from torch import Tensor, nn
from torchvision.ops import Conv2dNormActivation

from filterkit.filter.interfaces import FeatureInfo, ImageEncoder
from filterkit.filter.state import Features
from filterkit.registry import PluginArgs

from ._timm import TimmModel, create_features, output_positions


class TimmEncoder(ImageEncoder):
    """``h = proj(backbone(x)[out_index])``, skips = the levels ``skip_indices``."""

    class Args(PluginArgs):
        """Arguments of ``timm``.

        Attributes:
            model: timm model name.
            out_index: the feature level that is ``h`` (-1: the last).
            skip_indices: feature levels passed to the segmentation decoder as skips.
            output_stride: dilate the last stages to this stride (timm's ``output_stride``), or None.
            channels: project ``h`` to this many channels, or None to keep the backbone's.
            weights: local timm weights file, or None.
        """

        model: TimmModel
        out_index: int = -1
        skip_indices: tuple[int, ...] = ()
        output_stride: int | None = None
        channels: int | None = Field(None, gt=0)
        weights: Path | None = None

    def __init__(self, args: Args):
        super().__init__()
        extra = {} if args.output_stride is None else {"output_stride": args.output_stride}
        levels = (*args.skip_indices, args.out_index)
        self.backbone = create_features(args.model, args.weights, field="model.backbone.args.weights",
                                        out_indices=levels, **extra)
        self._positions = output_positions(self.backbone, levels, "timm (skip_indices, out_index)")
        channels, strides = self.backbone.feature_info.channels(), self.backbone.feature_info.reduction()
        out = args.channels or channels[-1]
        self.project = nn.Identity() if args.channels is None else Conv2dNormActivation(channels[-1], out, 1)
        self.feature_info = FeatureInfo(out, strides[-1], tuple(channels[:-1]), tuple(strides[:-1]))

    def forward(self, images: Tensor) -> Features:
        outputs = self.backbone(images)
        *skips, h = (outputs[p] for p in self._positions)
        return Features(h=self.project(h), skips=tuple(skips))
