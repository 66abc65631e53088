"""Fusion ``replace``: no memory, ``s_t = h_t`` (the per-frame model of the ablations)."""

from __future__ import annotations

from torch import Tensor

from filterkit.filter.fuse import Fusion, FusionResult
from filterkit.filter.interfaces import FeatureInfo
from filterkit.registry import PluginArgs


class Replace(Fusion):
    """``s_t = h_t``."""

    class Args(PluginArgs):
        """``replace`` has no arguments."""

    def __init__(self, args: Args, *, feature_info: FeatureInfo):
        super().__init__()

    def forward(self, predicted: Tensor, observed: Tensor) -> FusionResult:
        return FusionResult(observed)
