"""Flow teacher ``raft``: torchvision's RAFT (Teed & Deng, 2020) with weights from a local file, as in the paper.

The weights are torchvision's (``Raft_Large_Weights.C_T_SKHT_V2`` or ``Raft_Small_Weights.C_T_V2``), downloaded
once by the user (their ``.url``) and given by path; nothing is downloaded here. ``RAFT(image1, image2)`` returns
the flow at ``image1``'s pixels into ``image2``, so the teacher runs ``RAFT(target, source)``; frames are padded to
a multiple of 8 and mapped to ``[-1, 1]`` as RAFT expects.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import Field
from torch import Tensor
from torchvision.models.optical_flow import Raft_Large_Weights, Raft_Small_Weights, raft_large, raft_small

from filterkit.errors import CheckpointError
from filterkit.filter.interfaces import FlowTeacher
from filterkit.registry import PluginArgs

MODELS = {"raft_large": (raft_large, Raft_Large_Weights.C_T_SKHT_V2),
          "raft_small": (raft_small, Raft_Small_Weights.C_T_V2)}


class RAFTFlow(FlowTeacher):
    """A frozen torchvision RAFT."""

    class Args(PluginArgs):
        """Arguments of ``raft``.

        Attributes:
            model: ``raft_large`` (the paper's teacher) or ``raft_small``.
            weights: local file with the model's torchvision state dict.
            iterations: refinement iterations.
        """

        model: Literal["raft_large", "raft_small"] = "raft_large"
        weights: Path
        iterations: int = Field(12, ge=1)

    def __init__(self, args: Args):
        super().__init__()
        build, published = MODELS[args.model]
        path = args.weights.expanduser()
        if not path.is_file():
            raise CheckpointError(f"flow_teacher.args.weights: RAFT weights file {str(path)!r} does not exist; "
                                  f"download {args.model}'s weights once from {published.url} and give their path")
        self.net = build(weights=None)
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except PermissionError as exc:
            raise CheckpointError(f"flow_teacher.args.weights: {str(path)!r} cannot be read: {exc}") from None
        except (RuntimeError, ValueError, OSError, EOFError, pickle.UnpicklingError):
            raise CheckpointError(f"flow_teacher.args.weights: {str(path)!r} is not a {args.model} state dict: it "
                                  f"cannot be read as a torch file of tensors ({path.stat().st_size} bytes: cut "
                                  f"short or of another kind); download it again from {published.url}") from None
        try:
            self.net.load_state_dict(state)
        except (RuntimeError, TypeError, AttributeError) as exc:
            raise CheckpointError(f"flow_teacher.args.weights: {str(path)!r} is not a {args.model} state dict: "
                                  f"{exc}") from exc
        self.net.requires_grad_(False)
        self.iterations = args.iterations
        self.train(False)

    def train(self, mode: bool = True) -> RAFTFlow:
        """The teacher is frozen: always in eval mode (RAFT-large has batch norms)."""
        return super().train(False)

    @torch.no_grad()
    def forward(self, source: Tensor, target: Tensor) -> Tensor:
        H, W = target.shape[-2:]
        pad = (0, -W % 8, 0, -H % 8)
        source, target = (F.pad(2 * x - 1, pad, mode="replicate") for x in (source, target))
        flow = self.net(target, source, num_flow_updates=self.iterations)[-1]
        return flow[..., :H, :W]
