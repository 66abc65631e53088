"""The check at the start of a stage that every loss term can train something.

A term whose gradient reaches only frozen modules would be computed and weighted for the whole stage and change
nothing. Which modules a term reaches is read from autograd, not from a table: the stage's objective is run once on
one clip of the first batch with every parameter requiring gradients (in eval mode, under a forked RNG, so neither
the BatchNorm statistics nor the random streams move), and each term is differentiated with respect to the
parameters of each paper module.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import nn

from filterkit.data.sample import Clip
from filterkit.errors import FilterkitError, FrameSizeError, RecipeError, RecipeIssue


def first_clips(clip: Clip, n: int = 1) -> Clip:
    """The first ``n`` clips of a batch."""
    sequence = clip.sequence[:n] if isinstance(clip.sequence, list) else clip.sequence
    return replace(clip.map_tensors(lambda t: t[:n]), sequence=sequence)


@dataclass(frozen=True)
class GradientPaths:
    """Which paper modules each loss term's gradient reaches.

    Attributes:
        reached: term -> the paper modules whose parameters get a gradient from it.
        unused: trainable parameters that no term reaches (DDP must then look for unused parameters).
    """

    reached: dict[str, tuple[str, ...]]
    unused: tuple[str, ...]


def trace_gradient_paths(objective: nn.Module, model: nn.Module, clip: Clip) -> GradientPaths:
    """Runs ``objective`` on the first clip of a batch and finds which paper modules each term reaches.

    The model's ``requires_grad`` flags and train/eval modes are restored afterwards.

    Args:
        objective: ``forward(clip) -> {term: scalar}`` (a :class:`~filterkit.train.objectives.StageObjective`).
        model: the filter inside it.
        clip: a batch of the stage's data.
    """
    modules = model.paper_modules()
    names = {id(p): name for name, p in model.named_parameters()}
    flags = {p: p.requires_grad for p in model.parameters()}
    modes = {m: m.training for m in model.modules()}
    owned = [(m, p) for m, module in modules.items() for p in module.parameters()]
    params = [p for _, p in owned]
    reached: dict[str, tuple[str, ...]] = {}
    hit: set[int] = set()
    try:
        model.requires_grad_(True)
        model.eval()
        devices = [clip.images.device] if clip.images.device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices), torch.enable_grad():
            terms = objective(first_clips(clip))
            for term, value in terms.items():
                if not value.requires_grad:
                    reached[term] = ()
                    continue
                grads = torch.autograd.grad(value, params, retain_graph=True, allow_unused=True)
                got = {id(p) for p, g in zip(params, grads) if g is not None}
                hit |= got
                reached[term] = tuple(dict.fromkeys(m for m, p in owned if id(p) in got))
    finally:
        for p, flag in flags.items():
            p.requires_grad_(flag)
        for m, training in modes.items():
            m.train(training)
    unused = tuple(names[id(p)] for p in model.parameters() if p.requires_grad and id(p) not in hit)
    return GradientPaths(reached, unused)


#: state grids with fewer cells on a side than this are small enough for a plugin's limits (a padding, a correlation
#: pyramid, a flow teacher's minimum size) to be what fails
SMALL_GRID = 8


def checked_gradient_paths(objective: nn.Module, model: nn.Module, clip: Clip, trainable: tuple[str, ...],
                           loc: str) -> GradientPaths:
    """:func:`trace_gradient_paths` on ``clip``, then :func:`check_gradient_paths`: the stage's objective runs on its
    data (the filter's parts return what their interfaces promise) and every loss term trains something.

    Raises:
        RecipeError: a term reaches no trainable module.
        FilterkitError: the objective does not run on the clip because a part raised a
            :class:`~filterkit.errors.FrameSizeError`, or its state grid is smaller than :data:`SMALL_GRID` cells on
            a side, where plugins meet their limits (a padding wider than the grid, a flow teacher's minimum size):
            said at the stage with the frame size. Any other error is raised as it is.
    """
    try:
        paths = trace_gradient_paths(objective, model, clip)
    except Exception as error:  # torch's, OpenCV's or a plugin's own error on frames this small
        (H, W), stride = clip.images.shape[-2:], model.stride
        plugin_limit = min(H, W) // stride < SMALL_GRID and not isinstance(error, FilterkitError |
                                                                            torch.OutOfMemoryError)
        if not (isinstance(error, FrameSizeError) or plugin_limit):
            raise
        raise FilterkitError(f"{loc}: the stage does not run on its clips of {H}x{W} frames, a state grid of "
                             f"{H // stride}x{W // stride} cells: {type(error).__name__}: {error} (larger frames: "
                             "the dataset's size, data.dataset.args.size for filterkit's)") from error
    check_gradient_paths(paths, trainable, loc)
    return paths


def check_gradient_paths(paths: GradientPaths, trainable: tuple[str, ...], loc: str) -> None:
    """Every loss term must reach at least one trainable paper module.

    Raises:
        RecipeError: one issue per term that trains nothing, naming the frozen modules it reaches.
    """
    issues = []
    for term, reached in paths.reached.items():
        if set(reached) & set(trainable):
            continue
        if not reached:
            why = "does not depend on any parameter of the model"
        else:
            why = (f"reaches only frozen modules ({', '.join(reached)}), so it would train nothing; make one of them "
                   f"trainable in {loc}.trainable")
        issues.append(RecipeIssue(None, None, f"{loc}.losses.{term}", f"{why} (trainable: {', '.join(trainable)})"))
    if issues:
        raise RecipeError(issues)
