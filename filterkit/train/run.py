"""What the stages of one run share, and a stage's training state on disk: checkpoints written and restored.

The RNG states of every process are gathered into each checkpoint, so a resumed run draws the numbers the
interrupted one would have drawn (dropout, augmentation outside the datasets' own generators).
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from torch import nn
from torch.utils.data import Dataset

from filterkit.errors import RecipeError, RecipeIssue
from filterkit.train import checkpoint as ckpt
from filterkit.train import distributed as dist
from filterkit.train.data import build_dataset

#: Step checkpoints kept per stage besides ``final.pt``.
KEEP_STEP_CHECKPOINTS = 2


@dataclass(frozen=True)
class Run:
    """What every stage of one ``filterkit train`` run shares.

    Attributes:
        recipe: the validated recipe (``output.dir`` already resolved).
        recipe_yaml: the resolved recipe as YAML (stored in checkpoints).
        recipe_hash: its SHA-256.
        output: the output folder.
        ctx: this process.
        datasets: the datasets of the current stage's frames, by ``(split, frames, augment)``: consecutive stages
            with the same frames (and their validations) share one, and with it the clips it has cached.
    """

    recipe: Any
    recipe_yaml: str
    recipe_hash: str
    output: Path
    ctx: dist.Distributed
    datasets: dict[tuple[str, tuple[int, ...], bool], Dataset] = field(default_factory=dict, compare=False)

    def stage_folder(self, index: int) -> Path:
        """``OUTPUT/<stage name>``."""
        return self.output / self.recipe.stages[index].name

    def dataset(self, split: str, frames: list[int], augment: bool) -> Dataset:
        """The recipe's dataset of ``split`` with clips of ``frames``, augmented or not (training or validation,
        also of one split), shared with the previous stage when it had the same frames."""
        key = (split, tuple(frames), augment)
        if key not in self.datasets:
            for stale in [k for k in self.datasets if k[1] != key[1]]:  # another stage's frames: free its clips
                del self.datasets[stale]
            self.datasets[key] = build_dataset(self.recipe.data, split, frames, self.recipe.seed, augment=augment)
        return self.datasets[key]


@dataclass(frozen=True)
class Tally:
    """What a stage's steps so far add up to, over every run that trained them: the steps a non-finite loss
    skipped, the training wall time (seconds, of earlier attempts too), the attempt they belong to (0 unless a
    lock-in check restarted the stage, :mod:`filterkit.train.lock_in`) and the clips of each process's stream they
    took (:func:`clips_taken`)."""

    skipped: int = 0
    wall_s: float = 0.0
    attempt: int = 0
    clips: int = 0

    @classmethod
    def of(cls, payload: dict) -> Tally:
        """The tally a checkpoint stored (zeros for one written before it was stored)."""
        return cls(int(payload.get("skipped", 0)), float(payload.get("wall_s", 0.0)), int(payload.get("attempt", 0)),
                   int(payload.get("clips", 0)))


def seed_stage(seed: int, index: int, rank: int, attempt: int = 0) -> None:
    """Seeds python, numpy and torch for a stage from ``(seed, stage, rank)`` and, after a restart, the attempt: a
    stage run on its own draws the same numbers as in a run of all stages."""
    state = int(np.random.SeedSequence([seed, index, rank, *([attempt] if attempt else [])]).generate_state(1)[0])
    random.seed(state)
    np.random.seed(state)
    torch.manual_seed(state)


def _payload(run: Run, model: nn.Module, index: int, step: int, tally: Tally, optimizer, scheduler, rng: list,
             meters: list) -> dict:
    spec = run.recipe.stages[index]
    return {
        "format": ckpt.FORMAT, "stage": spec.name, "stage_index": index, "step": step, "steps": spec.steps,
        "skipped": tally.skipped, "wall_s": tally.wall_s, "attempt": tally.attempt, "clips": tally.clips,
        "complete": step >= spec.steps,
        "model": model.state_dict(),
        "module_prefixes": ckpt.module_prefixes(model), "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(), "rng": rng, "meters": meters,
        "world_size": run.ctx.world_size, "recipe": run.recipe_yaml, "recipe_hash": run.recipe_hash,
    }


def save_stage(run: Run, model: nn.Module, index: int, step: int, tally: Tally, optimizer, scheduler,
               meters: dict[str, Any] | None = None) -> None:
    """Writes the stage's checkpoint after ``step`` steps and what they add up to; every rank calls it.

    ``meters``: this rank's running sums of the loss terms (``{name: TermMeter.state()}``), gathered with the RNG
    states of every rank. A step checkpoint replaces the oldest of the :data:`KEEP_STEP_CHECKPOINTS` kept;
    ``final.pt``, after the last step, replaces them all.
    """
    rng = dist.gather_objects(ckpt.rng_state(run.ctx.device), run.ctx)  # collectives: every rank takes part
    meters = dist.gather_objects(meters or {}, run.ctx)
    if not run.ctx.is_main:
        return
    complete = step >= run.recipe.stages[index].steps
    folder = run.stage_folder(index)
    name = ckpt.FINAL_NAME if complete else ckpt.STEP_NAME.format(step=step)
    ckpt.save_atomic(_payload(run, model, index, step, tally, optimizer, scheduler, rng, meters), folder / name)
    ckpt.prune_step_checkpoints(folder, 0 if complete else KEEP_STEP_CHECKPOINTS)


def check_steps_left(run: Run, index: int, payload: dict) -> None:
    """That the recipe gives stage ``index`` at least the steps its checkpoint ``payload`` has trained.

    Raises:
        RecipeError: it gives fewer.
    """
    steps = run.recipe.stages[index].steps  # the stage the checkpoint's folder holds, wherever the recipe puts it now
    if int(payload["step"]) > steps:
        raise RecipeError([RecipeIssue(None, None, f"stages.{index}.steps",
                                       f"is {steps}, but {payload['path']} is at step {payload['step']}: give at least "
                                       f"{payload['step']} steps to resume it, or train the stage in a new output")])


def restore_stage(model: nn.Module, optimizer, scheduler, payload: dict, run: Run, index: int) -> int:
    """Loads a step checkpoint of stage ``index`` (of the recipe as it is now) into the model, optimiser and
    scheduler; returns its step.

    The optimiser's state (Adam's moments) and the schedule's position come from the checkpoint; its
    hyper-parameters (learning rate, weight decay, betas) and the schedule's base rate from the recipe as it is now,
    which for the recipe that wrote the checkpoint are the same. The recipe's steps are checked against it before
    (:func:`check_steps_left`).
    """
    ckpt.check_compatible(model, payload)
    model.load_state_dict(payload["model"])
    recipe_groups = [{k: v for k, v in group.items() if k != "params"} for group in optimizer.param_groups]
    base_lrs = list(scheduler.base_lrs)
    optimizer.load_state_dict(payload["optimizer"])
    scheduler.load_state_dict(payload["scheduler"])
    scheduler.base_lrs = base_lrs
    for group, hyper, base, factor in zip(optimizer.param_groups, recipe_groups, base_lrs, scheduler.lr_lambdas):
        group.update(hyper, lr=base * factor(scheduler.last_epoch))
    return int(payload["step"])


def clips_taken(payload: dict, index: int, world_size: int, per_rank: int) -> int:
    """How many clips of this process's stream the steps of a checkpoint of stage ``index`` took, where the stage
    resumes its stream: what the checkpoint counted (each run adds its steps times its batch per process, so the
    recipe may give the resumed stage another batch), or for a checkpoint that counts none its step times the batch
    per process of the recipe that wrote it (``per_rank``, this run's, without a recipe). Where the number of
    processes changed, the same share of the clips the job took: each process's ``k``-th clip of an epoch is the
    ``k W + rank``-th of the ``W`` processes' shuffled order (``DistributedSampler``), within an epoch of the same
    length for every ``W`` that divides the number of clips."""
    step, trained_world = int(payload["step"]), int(payload.get("world_size", world_size))
    trained = payload.get("recipe")
    if "clips" in payload:
        taken = int(payload["clips"])
    elif trained is not None:
        taken = step * (int(yaml.safe_load(trained)["stages"][index]["batch_size"]) // trained_world)
    else:
        taken = step * per_rank
    return taken * trained_world // world_size


def restored_meters(payload: dict, run: Run) -> dict[str, Any]:
    """This rank's running sums of the loss terms a checkpoint stored; none when the number of processes changed
    (or the checkpoint predates them)."""
    meters = payload.get("meters", [])
    return meters[run.ctx.rank] if len(meters) == run.ctx.world_size else {}


def restore_rng(payload: dict, run: Run, index: int, write) -> None:
    """Restores this rank's RNG states of a checkpoint (or reseeds when the number of processes changed)."""
    states = payload["rng"]
    if len(states) == run.ctx.world_size:
        ckpt.set_rng_state(states[run.ctx.rank], run.ctx.device)
        return
    write(f"note: {payload['path']} was written by {len(states)} process(es), this run has {run.ctx.world_size}: "
          "random streams restart (the run continues, but not bitwise as the original would have)")
    seed_stage(run.recipe.seed, index, run.ctx.rank + 1000 * int(payload["step"]))
