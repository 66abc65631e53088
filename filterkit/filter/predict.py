"""Predict steps: move the previous scene state into the present (docs/model.md, "Predict steps and fusions").

A filter's predict steps are a list in its recipe, run in order; each gets what the previous ones produced. The
paper's filter is ``[ego, object]``; its ablations are ``[]`` (per-frame), ``[flow]`` (flow-only) and ``[ego]``
(geom-only). A step holds no parameters of its own: it calls the filter's heads (``estimate_depth``,
``estimate_ego_motion``, ``estimate_residual_flow``) and the geometry functions, and reports its intermediates
under the names of :class:`~filterkit.filter.state.StepOutputs` fields.

Writing a step: subclass :class:`PredictStep`, give it an ``Args`` model, list the filter parts it needs in
``requires``, and register it in the ``filterkit.predict_steps`` entry-point group (``docs/model.md``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import torch
from torch import Tensor, nn

from filterkit.filter.contracts import PluginOutputError, check_intermediates, check_returned, check_state
from filterkit.filter.state import Features, FilterState

if TYPE_CHECKING:
    from filterkit.filter.structured import StructuredFilter


Move = Callable[[Tensor], tuple[Tensor, Tensor]]


@dataclass
class Prediction:
    """What a predict step sees at time ``t``.

    Attributes:
        previous: the filter state after frame ``t-1`` (``s_{t-1}``, ``h_{t-1}``, ``c_{t-1}``).
        features: ``h_t``.
        K: ``(B, 3, 3)`` intrinsics of the state grid.
        scene: ``(B, C, h, w)`` the state as the steps before this one left it (``s_{t-1}`` for the first step).
        camera: the camera state as the steps before this one left it (``c_{t-1}``, None for zeros).
        moves: the ``PredictResult.move`` of each step before this one (None for a step that offers none).
    """

    previous: FilterState
    features: Features
    K: Tensor
    scene: Tensor
    camera: Tensor | None = None
    moves: tuple[Move | None, ...] = ()

    def moved(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """A map of frame ``t-1`` on any grid (e.g. the frame ``x_{t-1}`` itself) moved as the steps before this one
        moved the state, and its coverage: ``x_{t-1}`` after the ego step is the ego-warped frame ``x^_t``."""
        return apply_moves(self.moves, x)


@dataclass
class PredictResult:
    """What a predict step returns.

    Attributes:
        scene: ``(B, C, h, w)`` the moved state.
        camera: the new camera state, or None to leave it as it was.
        intermediates: ``StepOutputs`` field name -> tensor, e.g. ``{"ego_warped": s_ego, "pose": T}``.
        move: the step's motion applied to another map of frame ``t-1``, on a grid of any size (the segmentation
            decoder's skip, for the filter's ``skip_memory``): ``x -> (moved x, coverage (B, 1, h, w) in [0, 1])``;
            None for a step that does not offer it.
    """

    scene: Tensor
    camera: Tensor | None = None
    intermediates: dict[str, Tensor] = field(default_factory=dict)
    move: Move | None = None


def apply_moves(moves: Sequence[Move | None], x: Tensor) -> tuple[Tensor, Tensor]:
    """``x`` moved by each of ``moves`` in turn, and where the result holds a point of ``x``: ``(B, 1, h, w)`` in
    [0, 1], the coverage so far moved along by each next move, times that move's own coverage (the ego warp's holes
    travel with the residual flow that follows it).

    Raises:
        PluginOutputError: a move is None (its step cannot move maps other than the state).
    """
    coverage = torch.ones_like(x[:, :1])
    for i, move in enumerate(moves):
        if move is None:
            raise PluginOutputError(f"model.predict.{i} cannot move maps other than the state (its PredictResult.move is "
                             "None), so no later step can read a map of frame t-1 moved by it")
        moved, covered = move(torch.cat([x, coverage], 1))
        x, coverage = moved[:, :-1], moved[:, -1:] * covered
    return x, coverage


class PredictStep(nn.Module, ABC):
    """One predict step. Built as ``cls(args)``.

    Attributes:
        requires: the filter parts the step calls (``depth_decoder``, ``pose_head``, ``residual_flow_decoder``);
            building a filter without them is an error that names the step.
    """

    requires: tuple[str, ...] = ()

    @abstractmethod
    def forward(self, model: StructuredFilter, p: Prediction) -> PredictResult:
        """Moves ``p.scene`` one step towards time ``t``."""


def run_predict_steps(
    steps: Sequence[PredictStep], model: StructuredFilter, p: Prediction
) -> tuple[Prediction, dict[str, Tensor], tuple[Move | None, ...]]:
    """Runs the predict steps in order, collecting their intermediates.

    Args:
        steps: the recipe's ``model.predict`` list, built.
        model: the filter whose heads the steps call.
        p: the prediction before any step (``p.scene = s_{t-1}``).

    Returns:
        The prediction after the last step, what every step reported (a later step's value wins when two report
        the same name), and each step's ``PredictResult.move``.
    """
    intermediates: dict[str, Tensor] = {}
    for step in steps:
        result = step(model, p)
        check_returned(step, "predict step", result, PredictResult)
        check_intermediates(step, "predict step", result.intermediates, p.previous.scene, p.features.image_size)
        check_state(step, "predict step", result.scene, p.scene)
        intermediates.update(result.intermediates)
        camera = p.camera if result.camera is None else result.camera
        p = Prediction(p.previous, p.features, p.K, result.scene, camera, (*p.moves, result.move))
    return p, intermediates, p.moves
