"""The checks of a run's stages before the first step of the first, so that a later stage's mistake is not found
hours into the run: those that need no data (frames and terms, trainable modules, the batch of one process,
BatchNorm, the flow teacher built) and those that read the data (each stage's training data hold a batch of its
clips, its first training and validation clips read and have a size divisible by the filter's stride, a teacher of
ground truth finds it, and the stage's objective runs on the first clip with every loss term reaching a module the
stage trains). ``filterkit train`` runs them before it writes anything; ``filterkit recipe check`` runs the
same.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from torch import nn

from filterkit.data.sample import Clip, collate_clips
from filterkit.errors import DataError, FilterkitError, RecipeError, RecipeIssue
from filterkit.filter.build import build_teacher
from filterkit.filter.interfaces import missing_ground_truth
from filterkit.train import distributed as dist
from filterkit.train.data import build_dataset, check_enough_clips, check_frame_size
from filterkit.train.gradient_paths import checked_gradient_paths
from filterkit.train.objectives import StageObjective
from filterkit.train.run import Run
from filterkit.train.stages import Freezing, fit_stage


def stage_teacher(spec, device: torch.device, loc: str) -> nn.Module | None:
    """The stage's flow teacher on ``device``, frozen and in eval mode; None when the stage has none.

    Raises:
        FilterkitError: the teacher cannot be built (e.g. a missing weights file), said at the stage ``loc``.
    """
    if spec.flow_teacher is None:
        return None
    return build_teacher(spec.flow_teacher, f"{loc}.flow_teacher").to(device)


def fit_stage_to_run(run: Run, model: nn.Module, index: int) -> tuple[int, Freezing]:
    """The checks of a stage that need no data; returns its batch per process and freezes the model for it.

    Raises:
        RecipeError: the stage's frames, loss terms, trainable modules or batch size do not fit.
    """
    spec, loc = run.recipe.stages[index], f"stages.{index}"
    per_rank = dist.per_rank_batch(spec.batch_size, run.ctx, f"{loc}.batch_size")
    return per_rank, fit_stage(model, spec, loc, per_rank)


@contextlib.contextmanager
def named_stage_data(run: Run, index: int) -> Iterator[None]:
    """A :class:`DataError` of the stage's training data, said with the stage, its frames, batch and split."""
    spec = run.recipe.stages[index]
    try:
        yield
    except DataError as exc:
        raise DataError(f"stage {index + 1} {spec.name!r} (stages.{index}: frames {spec.frames}, batch_size "
                        f"{spec.batch_size}) on data.train_split {run.recipe.data.train_split!r} of data.dataset "
                        f"{run.recipe.data.dataset.name!r}: {exc}") from exc


def _check_validation_data(run: Run, model: nn.Module, index: int) -> None:
    """Builds a stage's validation data and reads its first clip, so that a misspelt split or a broken file there
    fails before training, not after the stage (``data.val_split: null`` trains without validation)."""
    spec, data = run.recipe.stages[index], run.recipe.data
    if data.val_split is None:
        return
    try:
        dataset = build_dataset(data, data.val_split, spec.frames, run.recipe.seed, augment=False)
        if len(dataset):
            check_frame_size(dataset[0], model.stride)
    except DataError as exc:
        raise DataError(f"stage {index + 1} {spec.name!r}: its validation data (data.val_split {data.val_split!r}, "
                        f"frames {spec.frames}): {exc}; data.val_split: null trains without validation") from exc


def _check_training_data(run: Run, model: nn.Module, index: int) -> Clip:
    """Builds a stage's training data and reads its first clip, so that data too short for the stage's clips or its
    batch, a broken first file or frames the filter cannot run on fail before the first stage trains; returns that
    clip."""
    spec, data = run.recipe.stages[index], run.recipe.data
    with named_stage_data(run, index):
        dataset = build_dataset(data, data.train_split, spec.frames, run.recipe.seed, augment=False)
        per_rank = dist.per_rank_batch(spec.batch_size, run.ctx, f"stages.{index}.batch_size")
        check_enough_clips(dataset, dist.sampler(dataset, run.ctx, seed=0), per_rank)
        return check_frame_size(dataset[0], model.stride)


def _check_teacher_data(run: Run, index: int, teacher: nn.Module | None, first: Clip) -> None:
    """That the first training clip of a stage whose flow teacher reads ground truth holds what the teacher needs."""
    if teacher is None or not getattr(teacher, "needs_clip", False):
        return
    missing = missing_ground_truth(teacher, first)
    if missing:
        raise RecipeError([RecipeIssue(None, None, f"stages.{index}.flow_teacher", missing)])


#: the most pixels a frame may have for ``filterkit recipe check`` to run a stage's objective on the CPU: one clip of
#: Cityscapes' 1024x2048 frames, forward and backward, would take tens of GiB there (training runs it on its device)
CPU_CHECK_PIXELS = 256 * 512


def _check_objective(run: Run, model: nn.Module, index: int, teacher: nn.Module | None, first: Clip,
                     max_pixels: int | None) -> str | None:
    """The stage's objective on its first training clip, as the stage runs it at its start: the filter runs on the
    data's frames, its parts return what their interfaces promise, and every loss term reaches a module the stage
    trains (:func:`~filterkit.train.gradient_paths.checked_gradient_paths`). Returns a note instead where the frames
    have more than ``max_pixels`` pixels."""
    spec, loc = run.recipe.stages[index], f"stages.{index}"
    (H, W), device = first.images.shape[-2:], next(model.parameters()).device
    if max_pixels is not None and H * W > max_pixels:
        return (f"stage {index + 1} {spec.name!r}: its objective is not run on frames of {H}x{W} on the {device.type} "
                "(training runs it on its device before stage 1)")
    _, freezing = fit_stage_to_run(run, model, index)
    objective = StageObjective(model, spec, None if teacher is None else teacher.to(device), loc)
    checked_gradient_paths(objective, model, collate_clips([first]).to(device), freezing.trainable, loc)
    return None


def check_stages(run: Run, model: nn.Module, indices: list[int], data: bool = True,
                 max_pixels: int | None = None) -> list[str]:
    """The checks of every stage of a run before the first trains, so that a later stage's mistake is not found
    hours into the run (each stage freezes the model again when it starts): those that need no data (frames and
    terms, trainable modules, batch size and BatchNorm, the flow teacher built), for every stage, their mistakes said
    together; then, with ``data``, stage by stage, that the training data hold a batch of the stage's clips, that the
    first training and validation clips read and their height and width are multiples of the filter's stride,
    that a flow teacher which reads the clips' ground truth finds it in the first training clip, and that the
    stage's objective runs on that clip with every loss term reaching a module the stage trains (one forward and
    backward pass of one clip per stage, on the model's device, left out with a note for frames of more than
    ``max_pixels`` pixels; the stages share their files, so the first stage whose data fail says what the later ones
    would).

    Returns:
        The notes of the stages whose objective was not run.

    Raises:
        RecipeError: a stage's frames, loss terms, trainable modules or batch size do not fit, its flow teacher
            needs ground truth the data do not have, or a loss term reaches only frozen modules; also the mistakes
            of several stages that need no data together, a teacher that cannot be built with its message (which
            names its stage).
        DataError: a stage's training data are too short for its clips or batch, its validation split cannot be
            built, or its first training or validation clip cannot be read or is of a size the filter cannot run on.
        FilterkitError: a stage's flow teacher cannot be built, or its objective does not run on its clips (a
            plugin's limit on the frame size, a part that breaks its interface).
    """
    errors: list[FilterkitError] = []
    teachers: dict[int, nn.Module | None] = {}
    notes: list[str] = []
    for index in indices:
        try:
            fit_stage_to_run(run, model, index)
            teachers[index] = stage_teacher(run.recipe.stages[index], torch.device("cpu"), f"stages.{index}")
        except FilterkitError as exc:
            errors.append(exc)
    if len(errors) == 1:
        raise errors[0]
    if errors:
        raise RecipeError([issue for exc in errors for issue in (
            exc.issues if isinstance(exc, RecipeError) else [RecipeIssue(None, None, "", exc.user_message())])])
    for index in indices if data else ():
        first = _check_training_data(run, model, index)
        _check_validation_data(run, model, index)
        _check_teacher_data(run, index, teachers[index], first)
        note = _check_objective(run, model, index, teachers[index], first, max_pixels)
        notes += [note] if note else []
    return notes
