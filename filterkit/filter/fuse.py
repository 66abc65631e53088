"""Fusions: combine the predicted scene state with the current observation (paper, "Feature Fusion").

The paper's fusion is the update gate (``gate``): ``u = sigmoid(Conv_s(s_full) + Conv_h(h_t) + b)``,
``s_t = u * s_full + (1 - u) * h_t`` (eqs. 7-8). The ablations use ``convgru`` (an unstructured ConvGRU over
``h_t`` and ``s_{t-1}``) and ``replace`` (``s_t = h_t``: no memory, the per-frame model).

Writing a fusion: subclass :class:`Fusion`, give it an ``Args`` model and register it in the ``filterkit.fusions``
entry-point group (``docs/model.md``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

from torch import Tensor, nn


@dataclass
class FusionResult:
    """What a fusion returns.

    Attributes:
        state: ``(B, C, h, w)`` the fused scene state ``s_t``.
        intermediates: ``StepOutputs`` field name -> tensor, e.g. ``{"update_gate": u}``.
    """

    state: Tensor
    intermediates: dict[str, Tensor] = field(default_factory=dict)


class Fusion(nn.Module, ABC):
    """``s_t = fuse(prediction, h_t)``. Built as ``cls(args, feature_info=...)``."""

    @abstractmethod
    def forward(self, predicted: Tensor, observed: Tensor) -> FusionResult:
        """Fuses.

        Args:
            predicted: ``(B, C, h, w)`` the state after the predict steps (``s_full`` for MCDS-VSS; ``s_{t-1}``
                itself when the filter has no predict step).
            observed: ``(B, C, h, w)`` the current features ``h_t``.
        """
