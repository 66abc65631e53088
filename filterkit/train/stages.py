"""A training stage's set-up from its recipe entry: which stages run, what trains, the optimiser and the schedule.

The paper trains MCDS-VSS in four stages (section "Model Training", appendix table "training stages and
hyper-parameters"), each with its own trainable modules. A frozen paper module is in eval mode (BatchNorm keeps
its running statistics, dropout is off), its parameters have ``requires_grad = False``, and they are not given to
the optimiser; the trainable ones are in train mode.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import nn

from filterkit.errors import FilterkitError, RecipeError, RecipeIssue, close_matches
from filterkit.recipe.schema import OptimizerSpec, StageSpec
from filterkit.train.rollout import is_causal


def select_stages(stages: Sequence[StageSpec], which: int | str | None) -> list[int]:
    """Indices (0-based) of the stages to run: all of them, or the one named by ``--stage``.

    Args:
        stages: the recipe's stages.
        which: None for all, a 1-based index (``2`` or ``"2"``) or a stage name.

    Raises:
        RecipeError: the recipe has no stages.
        FilterkitError: ``which`` names none of them (said as ``--stage``, with the name meant).
    """
    if not stages:
        raise RecipeError([RecipeIssue(None, None, "stages", "the recipe has no training stages")])
    if which is None:
        return list(range(len(stages)))
    names = [s.name for s in stages]
    if isinstance(which, int) or str(which).isdigit():
        index = int(which)
        if 1 <= index <= len(stages):
            return [index - 1]
    elif which in names:
        return [names.index(which)]
    listed = ", ".join(f"{i + 1} ({n})" for i, n in enumerate(names))
    meant = close_matches(str(which), names)
    hint = f" (did you mean {meant[0]!r}?)" if meant else ""
    raise FilterkitError(f"--stage {which!r}: the recipe has no such stage{hint}; its stages: {listed}")


@dataclass(frozen=True)
class Freezing:
    """What trains in a stage.

    Attributes:
        trainable: names of the trainable paper modules.
        frozen: names of the frozen paper modules.
        parameters: the trainable parameters, in model order (what the optimiser gets).
    """

    trainable: tuple[str, ...]
    frozen: tuple[str, ...]
    parameters: tuple[nn.Parameter, ...]


def freeze(model: nn.Module, spec: StageSpec, loc: str) -> Freezing:
    """Sets ``requires_grad`` and train/eval mode of every paper module for a stage.

    Parameters outside the paper modules (there should be none) are frozen.

    Args:
        model: the filter; ``model.paper_modules()`` names its learnable modules.
        spec: the stage.
        loc: the stage's location in the recipe for messages, e.g. ``stages.1``.

    Raises:
        RecipeError: ``spec.trainable`` names a module this model does not have.
    """
    modules = model.paper_modules()
    absent = [m for m in spec.trainable if m not in modules]
    if absent:
        raise RecipeError([RecipeIssue(None, None, f"{loc}.trainable",
                                       f"{', '.join(absent)} not in this model; it has {', '.join(modules)}")])
    model.requires_grad_(False)
    for name in spec.trainable:
        modules[name].requires_grad_(True)
    set_modes(model, spec)
    trainable = {id(p) for name in spec.trainable for p in modules[name].parameters()}
    parameters = tuple(p for p in model.parameters() if id(p) in trainable)
    frozen = tuple(m for m in modules if m not in spec.trainable)
    return Freezing(tuple(m for m in modules if m in spec.trainable), frozen, parameters)


def check_batch_norm(model: nn.Module, freezing: Freezing, per_process: int, loc: str, field: str | None = None
                     ) -> None:
    """BatchNorm in train mode needs two clips or more per process (a pooled ``(1, C, 1, 1)`` input has no
    variance; PyTorch's own error would not say which recipe field to change). ``field`` names what set the batch
    (default: the stage's ``batch_size``).

    Raises:
        RecipeError: one clip per process and a trainable module with BatchNorm.
    """
    if per_process > 1:
        return
    modules = model.paper_modules()
    with_bn = [m for m in freezing.trainable
               if any(isinstance(x, nn.modules.batchnorm._BatchNorm) for x in modules[m].modules())]
    if with_bn:
        raise RecipeError([RecipeIssue(None, None, field or f"{loc}.batch_size", f"gives 1 clip per process, but the "
                                       f"BatchNorm layers of {', '.join(with_bn)} train on batch statistics and "
                                       "need 2 or more")])


def set_modes(model: nn.Module, spec: StageSpec) -> None:
    """Trainable paper modules in train mode, frozen ones (and the rest of the model) in eval mode."""
    model.eval()
    modules = model.paper_modules()
    for name in spec.trainable:
        modules[name].train()


def build_optimizer(parameters: Sequence[nn.Parameter], spec: OptimizerSpec) -> torch.optim.Optimizer:
    """The stage's optimiser over its trainable parameters (``adam`` | ``adamw`` | ``sgd``)."""
    params = list(parameters)
    if spec.name == "sgd":
        return torch.optim.SGD(params, lr=spec.lr, momentum=spec.momentum, weight_decay=spec.weight_decay)
    cls = torch.optim.AdamW if spec.name == "adamw" else torch.optim.Adam
    return cls(params, lr=spec.lr, betas=spec.betas, weight_decay=spec.weight_decay)


def lr_factor(spec: StageSpec) -> Callable[[int], float]:
    """The multiplier of the base learning rate at each step (0-based) of a stage.

    Linear warm-up over ``warmup_steps``, then ``constant``, ``cosine`` (from 1 down to ``min_lr_ratio`` at the
    last step) or ``step`` (times ``gamma`` every ``step_size`` steps).
    """
    s, steps = spec.schedule, spec.steps

    def factor(step: int) -> float:
        if step < s.warmup_steps:
            return (step + 1) / s.warmup_steps
        if s.name == "cosine":
            progress = (step - s.warmup_steps) / max(1, steps - 1 - s.warmup_steps)
            return s.min_lr_ratio + (1.0 - s.min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))
        if s.name == "step":
            return s.gamma ** ((step - s.warmup_steps) // s.step_size)
        return 1.0

    return factor


def build_scheduler(optimizer: torch.optim.Optimizer, spec: StageSpec) -> torch.optim.lr_scheduler.LambdaLR:
    """The stage's learning-rate schedule (stepped once per training step, a skipped one too, so that the rate
    follows the step count), see :func:`lr_factor`."""
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lr_factor(spec))


def active_terms(spec: StageSpec) -> dict[str, float]:
    """The loss terms of a stage with their weights; a weight of 0 turns a term off (a recipe that extends
    another drops an inherited term this way)."""
    return {term: weight for term, weight in spec.losses.items() if weight != 0}


def weighted_loss(spec: StageSpec, terms: dict[str, torch.Tensor]) -> torch.Tensor:
    """The stage's loss: its terms (``StageObjective``'s) weighted as the recipe weights them, summed in float32."""
    return sum(weight * terms[term].float() for term, weight in active_terms(spec).items())


def descend(loss: torch.Tensor, optimizer: torch.optim.Optimizer, parameters: Sequence[nn.Parameter],
            grad_clip: float | None) -> None:
    """One optimiser step on ``loss``: the gradients from zero, their norm over ``parameters`` clipped to
    ``grad_clip`` (the stage's; None: not clipped)."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if grad_clip is not None:
        torch.nn.utils.clip_grad_norm_(parameters, grad_clip)
    optimizer.step()


#: Terms computed on the unrolled filter, which needs a causal clip ending at the anchor.
UNROLLED_TERMS = ("residual_flow", "ego_photometric", "temporal_consistency")
#: Terms of the view synthesis, which need a source frame besides the anchor.
VIEW_SYNTHESIS_TERMS = ("photometric", "smoothness")


def check_stage(spec: StageSpec, loc: str) -> None:
    """Checks that a stage's frames and flow teacher suit its loss terms.

    Raises:
        RecipeError: no active term; no anchor (offset 0); a term of the unrolled filter on frames that do not end
            at the anchor or hold no frame before it; a view-synthesis term with the anchor alone; ``residual_flow``
            without a flow teacher.
    """
    frames, issues, terms = spec.frames, [], active_terms(spec)
    if 0 not in frames:
        issues.append(f"needs the anchor frame, offset 0, got {frames}")
    unrolled = [t for t in terms if t in UNROLLED_TERMS]
    if unrolled and (not is_causal(frames) or len(frames) < 2):
        issues.append(f"{', '.join(unrolled)} run(s) the causal filter over the clip, so the frames must end at the "
                      f"anchor and hold a frame before it (e.g. [-5, -4, -3, -2, -1, 0]), got {frames}")
    synthesis = [t for t in terms if t in VIEW_SYNTHESIS_TERMS]
    if synthesis and len(frames) < 2:
        issues.append(f"{', '.join(synthesis)} warp(s) a source frame into the anchor, so it needs two frames or "
                      f"more, got {frames}")
    located = [RecipeIssue(None, None, f"{loc}.frames", i) for i in issues]
    if not terms:
        located.insert(0, RecipeIssue(None, None, f"{loc}.losses",
                                      "every loss term has weight 0: the stage would train nothing"))
    if "residual_flow" in terms and getattr(spec, "flow_teacher", None) is None:
        located.append(RecipeIssue(None, None, f"{loc}.flow_teacher", "the residual_flow term distils a flow "
                                   "teacher's flow: name one (e.g. ground_truth on synthetic data, raft)"))
    if located:
        raise RecipeError(located)


def fit_stage(model: nn.Module, spec: StageSpec, loc: str, per_process: int) -> Freezing:
    """The checks of a stage that need no data (:func:`check_stage`, its ``trainable`` modules, BatchNorm against
    ``per_process`` clips); freezes ``model`` for the stage.

    Raises:
        RecipeError: the stage's frames, loss terms, trainable modules or batch size do not fit.
    """
    check_stage(spec, loc)
    freezing = freeze(model, spec, loc)
    check_batch_norm(model, freezing, per_process, loc)
    return freezing
