"""Fusion ``gate``: the update gate of MCDS-VSS (paper, "Feature Fusion", eqs. 7-8).

``u = sigmoid(Conv_s(s_full) + Conv_h(h_t) + b)``, ``s_t = u * s_full + (1 - u) * h_t``, with ``Conv_s`` and
``Conv_h`` blocks of two 3x3 convolutions (Conv + BN + ReLU, Conv) and a learned per-channel bias ``b``:
2.4M parameters for 256 channels, 2.6M for 270 (paper 2.6M).
"""

from __future__ import annotations

import torch
from pydantic import Field
from torch import Tensor, nn
from torchvision.ops import Conv2dNormActivation

from filterkit.filter.fuse import Fusion, FusionResult
from filterkit.filter.interfaces import FeatureInfo
from filterkit.registry import PluginArgs


def conv_block(channels: int, depth: int) -> nn.Sequential:
    """``depth`` 3x3 convolutions ``C -> C``: (Conv + BN + ReLU) x (depth - 1), then a bias-free Conv."""
    layers = [Conv2dNormActivation(channels, channels, 3) for _ in range(depth - 1)]
    return nn.Sequential(*layers, nn.Conv2d(channels, channels, 3, padding=1, bias=False))


class UpdateGate(Fusion):
    """``s_t = u * s + (1 - u) * h`` with a data-driven gate ``u`` per channel and pixel."""

    class Args(PluginArgs):
        """Arguments of ``gate``.

        Attributes:
            depth: convolutions in each of ``Conv_s`` and ``Conv_h``.
            bias_init: initial ``b`` (0: ``u`` starts around 0.5).
        """

        depth: int = Field(2, ge=1)
        bias_init: float = 0.0

    def __init__(self, args: Args, *, feature_info: FeatureInfo):
        super().__init__()
        self.conv_s = conv_block(feature_info.channels, args.depth)
        self.conv_h = conv_block(feature_info.channels, args.depth)
        self.bias = nn.Parameter(torch.full((feature_info.channels,), args.bias_init))

    def forward(self, predicted: Tensor, observed: Tensor) -> FusionResult:
        u = torch.sigmoid(self.conv_s(predicted) + self.conv_h(observed) + self.bias.view(1, -1, 1, 1))
        return FusionResult(u * predicted + (1 - u) * observed, {"update_gate": u})
