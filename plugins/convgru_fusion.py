"""Fusion ``convgru``: the unstructured RNN ablation (paper, table "filter designs"; Siam et al., 2017).

``s_t = ConvGRU(h_t, s_{t-1})``: the state is the GRU's hidden state and ``h_t`` its input (torchvision's ConvGRU,
3x3). With no predict step the state is not moved: the GRU must learn the scene's motion from data.
"""

from __future__ import annotations

from torch import Tensor
from torchvision.models.optical_flow.raft import ConvGRU

from filterkit.filter.fuse import Fusion, FusionResult
from filterkit.filter.interfaces import FeatureInfo
from filterkit.registry import PluginArgs


class ConvGRUFusion(Fusion):
    """``z, r`` gates and candidate over ``[s, h]``; ``s_t = (1 - z) s + z q``."""

    class Args(PluginArgs):
        """``convgru`` has no arguments: its width is the state's."""

    def __init__(self, args: Args, *, feature_info: FeatureInfo):
        super().__init__()
        self.gru = ConvGRU(input_size=feature_info.channels, hidden_size=feature_info.channels, kernel_size=3,
                           padding=1)

    def forward(self, predicted: Tensor, observed: Tensor) -> FusionResult:
        return FusionResult(self.gru(predicted, observed))
