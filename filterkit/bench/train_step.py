"""One training step of a stage on a random batch, for its peak memory and its time (``filterkit bench``)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from pydantic import BaseModel
from torch import nn

from filterkit.data.calibration import intrinsics_matrix
from filterkit.data.sample import Clip
from filterkit.train.objectives import StageObjective
from filterkit.train.loop import autocast
from filterkit.train.stages import build_optimizer, check_batch_norm, descend, freeze, weighted_loss


def random_clip(batch: int, frames: int, size: tuple[int, int], num_classes: int, device: torch.device) -> Clip:
    """A batch of random clips with every ground-truth field, so that any loss term and flow teacher can run.

    Images are uniform noise, labels random classes, depth 10 m, the camera still (identity poses), flows zero.
    """
    H, W = size
    B, T = batch, frames
    K = intrinsics_matrix(W / 2, W / 2, (W - 1) / 2, (H - 1) / 2).expand(B, 3, 3).clone()
    return Clip(
        images=torch.rand(B, T, 3, H, W), K=K, labels=torch.randint(0, num_classes, (B, T, H, W)),
        label_mask=torch.ones(B, T, dtype=torch.bool), frame_ids=torch.arange(T).expand(B, T).clone(),
        depth=torch.full((B, T, 1, H, W), 10.0), poses=torch.eye(4).expand(B, T, 4, 4).clone(),
        flow=torch.zeros(B, T, 2, H, W), residual_flow=torch.zeros(B, T, 2, H, W),
        moving=torch.zeros(B, T, 1, H, W, dtype=torch.bool), sequence=["bench"] * B,
    ).to(device)


def training_step(model: nn.Module, stage: BaseModel, index: int, size: tuple[int, int], batch: int,
                  device: torch.device, teacher: nn.Module | None, batch_field: str | None = None
                  ) -> Callable[[], None]:
    """The forward, backward and optimiser step of ``stage`` (the recipe's ``stages[index]``) on a random batch, in
    the training loop's precision (:func:`~filterkit.train.loop.autocast`), ready to run: the model frozen for the
    stage, the batch drawn on ``device`` and the optimiser built once, so that a timed call costs what a training
    step does.

    Args:
        model: the filter, on ``device``.
        stage: the stage's recipe entry (its frames, losses, trainable modules and optimiser).
        index: its position in the recipe, for messages.
        size: ``(H, W)`` of the frames.
        batch: clips per batch.
        device: where to run.
        teacher: the stage's flow teacher (:func:`~filterkit.train.start_checks.stage_teacher`); None for a stage
            without.
        batch_field: what set ``batch``, for the message of a batch BatchNorm cannot train on (default: the
            stage's ``batch_size``).

    Returns:
        The step, to be called once or more (each a step of the same batch), before the model is frozen for another
        stage: the freezing is this stage's while no other step is prepared.

    Raises:
        RecipeError: one clip and a trainable module with BatchNorm.
    """
    loc = f"stages.{index}"
    freezing = freeze(model, stage, loc)
    check_batch_norm(model, freezing, batch, loc, batch_field)
    objective = StageObjective(model, stage, teacher, loc)
    optimizer = build_optimizer(freezing.parameters, stage.optimizer)
    clip = random_clip(batch, len(stage.frames), size, model.num_classes, device)

    def step() -> None:
        with autocast(device):
            losses = objective(clip)
        descend(weighted_loss(stage, losses), optimizer, freezing.parameters, stage.grad_clip)

    return step
