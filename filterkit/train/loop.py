"""One training stage: set up from its recipe entry, train for its steps, checkpoint, validate.

Per step: a batch of clips, the stage objective's loss terms (under bf16 autocast on a GPU), their weighted sum,
a check that it is finite, backward, optional gradient clipping, the optimiser and scheduler steps. Loss terms are
summed on the device and read back only every ``output.log_every`` steps; checkpoints are written every
``output.checkpoint_every`` steps and at the end (``final.pt``).

Everything that can be wrong with a stage (its frames, trainable modules, batch size, a loss term that trains
nothing) is found before anything is written.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any

import torch
from torch import nn
from tqdm import tqdm

from filterkit.data.sample import Clip
from filterkit.environment import environment
from filterkit.errors import DataError, FilterkitError
from filterkit.outputs import write_text_atomic
from filterkit.train import checkpoint as ckpt
from filterkit.train import distributed as dist
from filterkit.train.data import stage_batches
from filterkit.train.gradient_paths import checked_gradient_paths
from filterkit.train.lock_in import LockInWatch, stage_data_seed
from filterkit.train.objectives import StageObjective
from filterkit.train.progress import StageProgress, TermMeter, last_logged
from filterkit.train.run import (
    Run,
    Tally,
    clips_taken,
    restore_rng,
    restore_stage,
    restored_meters,
    save_stage,
    seed_stage,
)
from filterkit.train.stages import (
    Freezing,
    active_terms,
    build_optimizer,
    build_scheduler,
    descend,
    set_modes,
    weighted_loss,
)
from filterkit.train.start_checks import fit_stage_to_run, named_stage_data, stage_teacher
from filterkit.train.validate import validate_stage


@dataclass
class Stage:
    """A stage ready to train.

    Attributes:
        index: 0-based index in the recipe.
        spec: its recipe entry.
        freezing: what trains.
        optimizer, scheduler: built from the spec (restored when resumed).
        objective: the loss terms as a module; ``trainer`` is the same, DDP-wrapped when several processes train.
        batches: this rank's batches from the first step to run on, ``per_rank`` clips each.
        start: steps already done.
        tally: how many of them were skipped (a non-finite loss with ``on_nonfinite: skip``), their wall time and
            the clips of this rank's stream they took.
        meters: the running sums of the loss terms at ``start`` (:meth:`~filterkit.train.progress.TermMeter.state`,
            by meter: ``log``, ``lock_in``), empty for a stage that starts at its first step.
    """

    index: int
    spec: Any
    freezing: Freezing
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    objective: StageObjective
    trainer: nn.Module
    batches: Iterator[Clip]
    per_rank: int
    start: int
    tally: Tally
    meters: dict[str, Any]


def set_up_stage(run: Run, model: nn.Module, index: int, resume_from: dict | None, write, spent: Tally = Tally()
                 ) -> Stage:
    """Freezes, builds the optimiser, schedule, objective and data of a stage and checks it on the first batch.

    ``spent``: what earlier attempts of the stage add up to, when a lock-in check restarted it (the attempt sets the
    seeds; :mod:`filterkit.train.lock_in`).

    Raises:
        RecipeError: frames, trainable modules, batch size or a loss term do not fit (nothing is written).
        CheckpointError: ``resume_from`` belongs to another model.
    """
    recipe, ctx, spec, loc = run.recipe, run.ctx, run.recipe.stages[index], f"stages.{index}"
    per_rank, freezing = fit_stage_to_run(run, model, index)
    optimizer = build_optimizer(freezing.parameters, spec.optimizer)
    scheduler = build_scheduler(optimizer, spec)
    objective = StageObjective(model, spec, stage_teacher(spec, ctx.device, loc), loc)
    start, tally = 0, spent
    if resume_from is not None:
        start = restore_stage(model, optimizer, scheduler, resume_from, run, index)
        tally = replace(Tally.of(resume_from), clips=clips_taken(resume_from, index, ctx.world_size, per_rank))
        if start < spec.steps:  # else trained to its end: the engine said it validates it
            write(f"resuming stage {index + 1} {spec.name!r} at step {start} from {resume_from['path']}")
    else:
        seed_stage(recipe.seed, index, ctx.rank, tally.attempt)

    data_seed = stage_data_seed(recipe.seed, index, tally.attempt)
    with named_stage_data(run, index):
        dataset = run.dataset(recipe.data.train_split, spec.frames, augment=True)
        batches = stage_batches(dataset, dist.sampler(dataset, ctx, seed=data_seed), per_rank, tally.clips,
                                recipe.data.num_workers, data_seed, pin_memory=ctx.device.type == "cuda")
    first = next(batches)
    paths = checked_gradient_paths(objective, model, first.to(ctx.device), freezing.trainable, loc)
    if paths.unused:
        write(f"note: {len(paths.unused)} trainable parameter(s) get no gradient in this stage, e.g. "
              f"{paths.unused[0]}")
    trainer = dist.wrap(objective, ctx, find_unused_parameters=bool(paths.unused))
    if resume_from is not None:
        restore_rng(resume_from, run, index, write)
    meters = restored_meters(resume_from, run) if resume_from is not None else {}
    return Stage(index, spec, freezing, optimizer, scheduler, objective, trainer,
                 itertools.chain([first], batches), per_rank, start, tally, meters)


def _nonfinite(stage: Stage, step: int, terms: dict[str, torch.Tensor], ctx: dist.Distributed) -> FilterkitError:
    """The error of a step whose loss is not finite on some rank, with the terms of each such rank (a collective)."""
    listed = ", ".join(f"{k}={float(v.detach()):.6g}" for k, v in terms.items())
    finite = all(math.isfinite(float(v.detach())) for v in terms.values())
    where = [f"rank {rank}: {text}" for rank, (ok, text) in enumerate(dist.gather_objects((finite, listed), ctx))
             if not ok]
    terms_text = "; ".join(where) if ctx.world_size > 1 and where else listed
    return FilterkitError(f"stage {stage.index + 1} {stage.spec.name!r}, step {step}: the loss is not finite "
                          f"({terms_text}); set stages.{stage.index}.on_nonfinite: skip to skip such steps")


def autocast(device: torch.device) -> contextlib.AbstractContextManager:
    """The training steps' precision: bfloat16 autocast on the GPU, float32 on the CPU."""
    if device.type == "cuda":
        return torch.autocast("cuda", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def train_steps(run: Run, model: nn.Module, stage: Stage, progress: StageProgress) -> dict[str, Any]:
    """The optimisation loop of a stage from ``stage.start`` to its last step.

    Returns:
        ``{"wall_s", "total_wall_s", "skipped", "loss"}``: the loop's wall time, the stage's over every run that
        trained it, the skipped steps and the last logged record.

    Raises:
        FilterkitError: a non-finite loss with ``on_nonfinite: stop``.
    """
    ctx, spec, out = run.ctx, stage.spec, run.recipe.output
    weights = active_terms(spec)
    meter, skipped, last = TermMeter(tuple(weights), ctx.device), stage.tally.skipped, {}
    silent = set(weights)  # the weighted terms that were 0 at every logged step so far
    watch = LockInWatch(spec.lock_in, ctx.device)
    meter.load_state(stage.meters.get("log"))
    watch.meter.load_state(stage.meters.get("lock_in"))
    began = tick = time.perf_counter()
    logged = stage.start  # the step of the last log line
    for step, clip in zip(range(stage.start, spec.steps), stage.batches):
        clip = clip.to(ctx.device, non_blocking=True)
        with autocast(ctx.device):
            terms = stage.trainer(clip)
        loss = weighted_loss(spec, terms)
        if dist.any_rank(not bool(torch.isfinite(loss)), ctx):
            if spec.on_nonfinite == "stop":
                raise _nonfinite(stage, step + 1, terms, ctx)
            skipped += 1
            progress.write(f"step {step + 1}: non-finite loss, skipped ({skipped} so far)")
        else:
            descend(loss, stage.optimizer, stage.freezing.parameters, spec.grad_clip)
            meter.update(terms)
            watch.update(step + 1, terms)
        lr = stage.optimizer.param_groups[0]["lr"]  # this step's, before the schedule moves on
        stage.scheduler.step()
        progress.advance()
        done = step + 1
        if done % out.log_every == 0 or done == spec.steps:
            means, now = meter.mean(ctx), time.perf_counter()
            silent -= {k for k, v in means.items() if v != 0.0}
            last = {"loss": sum(weights[k] * v for k, v in means.items()), **means,
                    "lr": lr,
                    "samples_per_s": (done - logged) * spec.batch_size / (now - tick), "skipped": skipped}
            progress.log(done, last)
            tick, logged = now, done
        watch.check(done, ctx, stage.tally.wall_s + time.perf_counter() - began)
        if done % out.checkpoint_every == 0 or done == spec.steps:
            tally = Tally(skipped, stage.tally.wall_s + time.perf_counter() - began, stage.tally.attempt,
                          stage.tally.clips + (done - stage.start) * stage.per_rank)
            save_stage(run, model, stage.index, done, tally, stage.optimizer, stage.scheduler,
                       {"log": meter.state(), "lock_in": watch.meter.state()})
    for term in sorted(silent if stage.start < spec.steps else ()):
        progress.write(f"stage {stage.index + 1} {spec.name!r}: stages.{stage.index}.losses.{term} (weight "
                       f"{weights[term]:g}) was 0 at every step, so it trained nothing"
                       + (": no clip held a labelled frame (data without labels? then weight it 0)"
                          if term == "segmentation" else ""))
    if stage.start == spec.steps:  # resumed at the step where the recipe now ends the stage: it is complete
        save_stage(run, model, stage.index, stage.start, stage.tally, stage.optimizer, stage.scheduler)
    wall = time.perf_counter() - began
    last = last or last_logged(progress.path, stage.index + 1)  # a finished stage validated again: its last line
    return {"wall_s": wall, "total_wall_s": stage.tally.wall_s + wall, "skipped": skipped, "loss": last}


def _validate(run: Run, index: int, objective: StageObjective, spec) -> dict[str, float]:
    if run.recipe.data.val_split is None:
        return {}
    try:
        data = run.dataset(run.recipe.data.val_split, spec.frames, augment=False)
        return validate_stage(objective, data, spec.batch_size, run.ctx.device)
    except FilterkitError as exc:
        exc.add_note(f"in the validation at the end of stage {index + 1} {spec.name!r}, whose final.pt is written: "
                     "with the file fixed or removed, --resume validates it and goes on (`filterkit recipe check "
                     "--all-data` reads every clip of every split the stages read)")
        raise


def run_stage(run: Run, model: nn.Module, index: int, resume_from: dict | None = None, spent: Tally = Tally()
              ) -> dict[str, Any]:
    """Trains one stage of the recipe.

    Args:
        run: the run.
        model: the filter, with the weights the stage starts from.
        index: 0-based index of the stage in ``run.recipe.stages``.
        resume_from: a step checkpoint of this stage to continue from, or None to start the stage.
        spent: what the earlier attempts of a stage restarted by its lock-in check add up to.

    Returns:
        The stage summary (also written to ``OUTPUT/<stage>/summary.json``): steps, wall time (``wall_s`` over every
        run that trained the stage, ``run_wall_s`` this run's), samples/s of this run, the last logged loss terms,
        skipped steps, validation numbers and the final checkpoint's path.

    Raises:
        RecipeError: the stage's frames, trainable modules, batch size or loss terms do not fit the model (before
            anything is written).
        FilterkitError: a non-finite loss with ``on_nonfinite: stop``.
        NotLockedIn: the stage's lock-in check failed (:mod:`filterkit.train.lock_in`).
    """
    ctx, spec = run.ctx, run.recipe.stages[index]
    write = tqdm.write if ctx.is_main else (lambda _: None)
    stage = set_up_stage(run, model, index, resume_from, write, spent)
    folder = run.stage_folder(index)
    if ctx.is_main:
        folder.mkdir(parents=True, exist_ok=True)
    if resume_from is None and stage.tally.attempt > 0:  # a run killed before this attempt's first checkpoint
        save_stage(run, model, index, 0, stage.tally, stage.optimizer, stage.scheduler)  # resumes in it
    progress = StageProgress(run.output, index + 1, len(run.recipe.stages), spec.name, spec.steps, stage.start, ctx,
                             run.recipe.output.tensorboard)
    try:
        try:
            with named_stage_data(run, index):  # a clip that a step's batch finds broken
                stats = train_steps(run, model, stage, progress)
        except DataError as exc:
            raise DataError(f"{exc}\n(`filterkit train RECIPE --resume` goes on from the stage's last checkpoint in "
                            f"{folder} once the data are fixed; `filterkit recipe check --all-data RECIPE` reads every "
                            "clip)") from exc
        wall, steps = stats["wall_s"], spec.steps - stage.start
        summary = {"stage": spec.name, "index": index + 1, "steps": spec.steps, "start_step": stage.start,
                   "wall_s": stats["total_wall_s"], "run_wall_s": wall,
                   "samples_per_s": steps * spec.batch_size / wall if wall > 0 else float("nan"),
                   "skipped": stats["skipped"], "attempts": stage.tally.attempt + 1, "loss": stats["loss"],
                   "checkpoint": str(folder / ckpt.FINAL_NAME), "validation": {},
                   "processes": {"world_size": ctx.world_size,
                                 "backend": torch.distributed.get_backend() if ctx.active else None},
                   "machine": environment()}
        if ctx.is_main:
            summary["validation"] = _validate(run, index, stage.objective, spec)
            write_text_atomic(folder / "summary.json", json.dumps(summary, indent=2))
            write(_summary_line(summary, spec))
    finally:
        progress.close()
    set_modes(model, spec)
    dist.barrier(ctx)
    return summary


def _summary_line(summary: dict[str, Any], spec) -> str:
    loss = summary["loss"]
    terms = ", ".join(f"{k} {v:.4g}" for k, v in loss.items() if k in active_terms(spec))
    validation = ", ".join(f"{k} {v:.4g}" for k, v in summary["validation"].items()) or "none"
    resumed = f", {summary['wall_s']:.1f} s with the runs before" if summary["start_step"] else ""
    return (f"stage {summary['index']} {spec.name!r}: {summary['steps'] - summary['start_step']} steps in "
            f"{summary['run_wall_s']:.1f} s ({summary['samples_per_s']:.1f} samples/s{resumed}), skipped "
            f"{summary['skipped']}; "
            f"loss {loss.get('loss', float('nan')):.4g} ({terms}); validation: {validation}")
