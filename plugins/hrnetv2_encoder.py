"""HRNetV2 encoder: timm's HRNet branches, upsampled to the finest one and concatenated (Wang et al., 2020).

The paper's large variant: HRNetV2-W18. timm's ``features_only`` HRNet returns its classification ``incre``
features unless ``feature_location=''``, which returns the raw branches (18, 36, 72, 144 channels at strides 4, 8,
16, 32; 9.56M parameters). HRNetV2 upsamples every branch bilinearly to stride 4 and concatenates them:
``h_t`` has 270 channels at stride 4.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from pydantic import field_validator
from torch import Tensor

from filterkit.filter.interfaces import FeatureInfo, ImageEncoder
from filterkit.filter.state import Features
from filterkit.registry import PluginArgs

from ._timm import TimmModel, create_features


class HRNetV2Encoder(ImageEncoder):
    """``h = concat(up(b_4), up(b_8), up(b_16), up(b_32))`` at stride 4."""

    class Args(PluginArgs):
        """Arguments of ``hrnetv2``.

        Attributes:
            model: a timm HRNet (``hrnet_w18``, ``hrnet_w18_small``, ...).
            weights: local timm weights file of ``model`` (ImageNet, as in the paper), or None.
        """

        model: TimmModel = "hrnet_w18"
        weights: Path | None = None

        @field_validator("model")
        @classmethod
        def _an_hrnet(cls, model: str) -> str:
            if not model.startswith("hrnet"):
                raise ValueError(f"expected a timm HRNet (hrnet_w18, hrnet_w18_small, ...), got {model!r}")
            return model

    def __init__(self, args: Args):
        super().__init__()
        self.backbone = create_features(args.model, args.weights, field="model.backbone.args.weights",
                                        feature_location="", out_indices=(1, 2, 3, 4))
        channels, strides = self.backbone.feature_info.channels(), self.backbone.feature_info.reduction()
        self.feature_info = FeatureInfo(sum(channels), strides[0])
        self.coarsest = strides[-1]

    def forward(self, images: Tensor) -> Features:
        H, W = images.shape[-2:]
        if H % self.coarsest or W % self.coarsest:  # its branches are fused, so they must meet at every stride
            raise ValueError(f"backbone hrnetv2: height and width must be multiples of {self.coarsest}, the stride "
                             f"of HRNet's coarsest branch, got {H}x{W}")
        branches = self.backbone(images)
        size = branches[0].shape[-2:]
        up = [branches[0]] + [F.interpolate(b, size=size, mode="bilinear", align_corners=False) for b in branches[1:]]
        return Features(h=torch.cat(up, dim=1))
