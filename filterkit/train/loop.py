"""One training stage: set up from its recipe entry, train for its steps, checkpoint, validate.

Per step: a batch of clips, the stage objective's loss terms (under bf16 autocast on a GPU), their weighted sum,
a check that it is finite, backward, optional gradient clipping, the optimiser and scheduler steps. Loss terms are
summed on the device and read back only every ``output.log_every`` steps; checkpoints are written every
``output.checkpoint_every`` steps and at the end (``final.pt``).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import random
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader

from filterkit.data.sample import collate_clips
from filterkit.errors import DataError, FilterkitError
from filterkit.registry import build
from filterkit.train import checkpoint as ckpt
from filterkit.train import distributed as dist
from filterkit.train.data import build_dataset, stage_batches
from filterkit.train.gradient_paths import check_gradient_paths, trace_gradient_paths
from filterkit.train.objectives import StageObjective
from filterkit.train.progress import StageProgress, TermMeter
from filterkit.train.stages import build_optimizer, build_scheduler, check_frames, freeze, set_modes
from filterkit.train.validate import validate

#: Step checkpoints kept per stage besides ``final.pt``.
KEEP_STEP_CHECKPOINTS = 2
#: Validation batches (of the stage's batch size) at the end of a stage.
VALIDATION_BATCHES = 4


@dataclass(frozen=True)
class Run:
    """What every stage of one ``filterkit train`` run shares.

    Attributes:
        recipe: the validated recipe (``output.dir`` already resolved).
        recipe_yaml: the resolved recipe as YAML (stored in checkpoints).
        recipe_hash: its SHA-256.
        output: the output folder.
        ctx: this process.
    """

    recipe: Any
    recipe_yaml: str
    recipe_hash: str
    output: Path
    ctx: dist.Distributed

    def stage_folder(self, index: int) -> Path:
        """``OUTPUT/<stage name>``."""
        return self.output / self.recipe.stages[index].name


def seed_stage(seed: int, index: int, rank: int) -> None:
    """Seeds python, numpy and torch for a stage from ``(seed, stage, rank)``: a stage run on its own draws the
    same numbers as in a run of all stages."""
    state = int(np.random.SeedSequence([seed, index, rank]).generate_state(1)[0])
    random.seed(state)
    np.random.seed(state)
    torch.manual_seed(state)


def _teacher(spec, device: torch.device) -> nn.Module | None:
    if spec.flow_teacher is None:
        return None
    teacher = build("flow_teachers", spec.flow_teacher.name, spec.flow_teacher.args)
    return teacher.to(device).eval().requires_grad_(False)


def _payload(run: Run, model: nn.Module, index: int, step: int, optimizer, scheduler, rng: list) -> dict:
    spec = run.recipe.stages[index]
    return {
        "format": ckpt.FORMAT, "stage": spec.name, "stage_index": index, "step": step, "steps": spec.steps,
        "complete": step >= spec.steps, "model": model.state_dict(), "module_prefixes": ckpt.module_prefixes(model),
        "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(), "rng": rng,
        "world_size": run.ctx.world_size, "recipe": run.recipe_yaml, "recipe_hash": run.recipe_hash,
    }


def _save(run: Run, model, index: int, step: int, optimizer, scheduler) -> None:
    rng = dist.gather_objects(ckpt.rng_state(), run.ctx)  # a collective: every rank takes part
    if not run.ctx.is_main:
        return
    folder = run.stage_folder(index)
    if step >= run.recipe.stages[index].steps:
        ckpt.save_atomic(_payload(run, model, index, step, optimizer, scheduler, rng), folder / ckpt.FINAL_NAME)
        return
    ckpt.save_atomic(_payload(run, model, index, step, optimizer, scheduler, rng),
                     folder / ckpt.STEP_NAME.format(step=step))
    ckpt.prune_step_checkpoints(folder, KEEP_STEP_CHECKPOINTS)


def _restore(model, optimizer, scheduler, payload: dict, run: Run, write) -> int:
    ckpt.check_compatible(model, payload)
    if payload["recipe_hash"] != run.recipe_hash:
        write(f"note: {payload['path']} was written by another version of the recipe "
              f"({payload['recipe_hash'][:12]}, now {run.recipe_hash[:12]}); continuing with the recipe as it is now")
    model.load_state_dict(payload["model"])
    optimizer.load_state_dict(payload["optimizer"])
    scheduler.load_state_dict(payload["scheduler"])
    return int(payload["step"])


def _restore_rng(payload: dict, run: Run, index: int, write) -> None:
    states = payload["rng"]
    if len(states) == run.ctx.world_size:
        ckpt.set_rng_state(states[run.ctx.rank])
        return
    write(f"note: {payload['path']} was written by {len(states)} process(es), this run has {run.ctx.world_size}: "
          "random streams restart (the run continues, but not bitwise as the original would have)")
    seed_stage(run.recipe.seed, index, run.ctx.rank + 1000 * int(payload["step"]))


def _nonfinite(spec, index: int, step: int, terms: dict[str, torch.Tensor]) -> FilterkitError:
    listed = ", ".join(f"{k}={float(v):.6g}" for k, v in terms.items())
    return FilterkitError(f"stage {index + 1} {spec.name!r}, step {step}: the loss is not finite ({listed}); "
                          f"set stages.{index}.on_nonfinite: skip to skip such steps")


def _autocast(device: torch.device):
    if device.type == "cuda":
        return torch.autocast("cuda", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def run_stage(run: Run, model: nn.Module, index: int, resume_from: dict | None = None) -> dict[str, Any]:
    """Trains one stage of the recipe.

    Args:
        run: the run.
        model: the filter, with the weights the stage starts from.
        index: 0-based index of the stage in ``run.recipe.stages``.
        resume_from: a step checkpoint of this stage to continue from, or None to start the stage.

    Returns:
        The stage summary (also written to ``OUTPUT/<stage>/summary.json``): steps, wall time, samples/s, the
        last logged loss terms, skipped steps, validation numbers and the final checkpoint's path.

    Raises:
        RecipeError: the stage's frames, trainable modules, batch size or loss terms do not fit the model (before
            the first step).
        FilterkitError: a non-finite loss with ``on_nonfinite: stop``.
    """
    recipe, ctx, spec, loc = run.recipe, run.ctx, run.recipe.stages[index], f"stages.{index}"
    check_frames(spec, loc)
    per_rank = dist.per_rank_batch(spec.batch_size, ctx, f"{loc}.batch_size")
    freezing = freeze(model, spec, loc)
    optimizer = build_optimizer(freezing.parameters, spec.optimizer)
    scheduler = build_scheduler(optimizer, spec)
    objective = StageObjective(model, spec, _teacher(spec, ctx.device), loc)
    progress = StageProgress(run.output, index + 1, len(recipe.stages), spec.name, spec.steps,
                             int(resume_from["step"]) if resume_from else 0, ctx, recipe.output.tensorboard)
    start = 0
    if resume_from is not None:
        start = _restore(model, optimizer, scheduler, resume_from, run, progress.write)
        progress.write(f"resuming stage {index + 1} {spec.name!r} at step {start} from {resume_from['path']}")
    else:
        seed_stage(recipe.seed, index, ctx.rank)

    dataset = build_dataset(recipe.data, recipe.data.train_split, spec.frames, recipe.seed, augment=True)
    sampler = dist.sampler(dataset, ctx, seed=recipe.seed + index)
    batches = stage_batches(dataset, sampler, per_rank, start, recipe.data.num_workers, recipe.seed + index,
                            pin_memory=ctx.device.type == "cuda")
    first = next(batches)
    paths = trace_gradient_paths(objective, model, first.to(ctx.device))
    check_gradient_paths(paths, freezing.trainable, loc)
    if paths.unused:
        progress.write(f"note: {len(paths.unused)} trainable parameter(s) get no gradient in this stage, e.g. "
                       f"{paths.unused[0]}")
    trainer = dist.wrap(objective, ctx, find_unused_parameters=bool(paths.unused))
    if resume_from is not None:
        _restore_rng(resume_from, run, index, progress.write)

    weights, out = dict(spec.losses), recipe.output
    meter, skipped, last = TermMeter(tuple(weights), ctx.device), 0, {}
    began = tick = time.perf_counter()
    for step, clip in zip(range(start, spec.steps), itertools.chain([first], batches)):
        clip = clip.to(ctx.device, non_blocking=True)
        with _autocast(ctx.device):
            terms = trainer(clip)
        loss = sum(w * terms[k].float() for k, w in weights.items())
        if dist.any_rank(not bool(torch.isfinite(loss)), ctx):
            if spec.on_nonfinite == "stop":
                raise _nonfinite(spec, index, step + 1, terms)
            skipped += 1
            progress.write(f"step {step + 1}: non-finite loss, skipped ({skipped} so far)")
        else:
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if spec.grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(freezing.parameters, spec.grad_clip)
            optimizer.step()
            meter.update(terms)
        scheduler.step()
        progress.advance()
        done = step + 1
        if done % out.log_every == 0 or done == spec.steps:
            steps_logged = meter.count
            means = meter.mean(ctx)
            now = time.perf_counter()
            last = {"loss": sum(weights[k] * v for k, v in means.items()), **means,
                    "lr": scheduler.get_last_lr()[0], "samples_per_s": steps_logged * spec.batch_size / (now - tick),
                    "skipped": skipped}
            progress.log(done, last)
            tick = now
        if done % out.checkpoint_every == 0 or done == spec.steps:
            _save(run, model, index, done, optimizer, scheduler)
    wall = time.perf_counter() - began

    summary = {"stage": spec.name, "index": index + 1, "steps": spec.steps, "start_step": start, "wall_s": wall,
               "samples_per_s": (spec.steps - start) * spec.batch_size / wall if wall > 0 else float("nan"),
               "skipped": skipped, "loss": last, "checkpoint": str(run.stage_folder(index) / ckpt.FINAL_NAME),
               "validation": {}}
    if ctx.is_main:
        summary["validation"] = _validate(run, objective, spec, progress.write)
        (run.stage_folder(index) / "summary.json").write_text(json.dumps(summary, indent=2))
        terms_text = ", ".join(f"{k} {v:.4g}" for k, v in last.items() if k in weights)
        val_text = ", ".join(f"{k} {v:.4g}" for k, v in summary["validation"].items()) or "no ground truth"
        progress.write(f"stage {index + 1} {spec.name!r}: {spec.steps - start} steps in {wall:.1f} s "
                       f"({summary['samples_per_s']:.1f} samples/s), skipped {skipped}; loss {last.get('loss', 0):.4g}"
                       f" ({terms_text}); validation: {val_text}")
    progress.close()
    set_modes(model, spec)
    dist.barrier(ctx)
    return summary


def _validate(run: Run, objective: StageObjective, spec, write) -> dict[str, float]:
    recipe = run.recipe
    try:
        data = build_dataset(recipe.data, recipe.data.val_split, spec.frames, recipe.seed, augment=False)
    except DataError as exc:
        write(f"no validation: {exc}")
        return {}
    loader = DataLoader(data, batch_size=spec.batch_size, shuffle=False, collate_fn=collate_clips)
    return validate(objective, itertools.islice(loader, VALIDATION_BATCHES), run.ctx.device)
