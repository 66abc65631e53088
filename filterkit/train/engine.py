"""``filterkit train``: the recipe's stages in order, each from the previous stage's final checkpoint.

Output layout (``OUTPUT`` = ``--output`` or the recipe's ``output.dir``)::

    OUTPUT/recipe.yaml               the resolved recipe
    OUTPUT/metrics.jsonl             one line per logged step of every stage
    OUTPUT/<stage>/step_0000200.pt   the two newest step checkpoints of a running stage
    OUTPUT/<stage>/final.pt          the stage's last step; the next stage starts from its weights
    OUTPUT/<stage>/summary.json      wall time, samples/s, last losses, validation numbers, the machine

``--stage N`` (1-based index or name) runs one stage, starting from the previous stage's ``final.pt``. ``--resume``
continues every stage that is not finished from its newest complete checkpoint and passes over finished ones.
Without ``--resume``, a stage whose folder already holds checkpoints is an error rather than overwritten.
"""

from __future__ import annotations

import json
import os
import socket
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

import torch
from torch import nn

from filterkit.errors import CheckpointError, FilterkitError, RecipeError
from filterkit.outputs import hold_folder, output_folder, write_text_atomic
from filterkit.recipe.load import dump_recipe
from filterkit.train import checkpoint as ckpt
from filterkit.train import distributed as dist
from filterkit.train.lock_in import NotLockedIn
from filterkit.train.loop import run_stage
from filterkit.train.recipe_changes import check_recipe_changes
from filterkit.train.run import Run, Tally, check_steps_left
from filterkit.train.stages import select_stages
from filterkit.train.start_checks import check_stages


def _with_output(recipe: Any, output: str | Path | None) -> Any:
    if output is None:
        return recipe
    return recipe.model_copy(update={"output": recipe.output.model_copy(update={"dir": Path(output)})})


def build_model(recipe: Any, device: torch.device) -> nn.Module:
    """The recipe's filter on ``device``, its first weights drawn from the recipe's ``seed``."""
    from filterkit.filter.build import build_filter

    torch.manual_seed(recipe.seed)
    return build_filter(recipe.model).to(device)


def _has_checkpoints(folder: Path) -> bool:
    return (folder / ckpt.FINAL_NAME).exists() or bool(ckpt.step_checkpoints(folder))


def _start_weights(run: Run, model: nn.Module, index: int, in_memory: int | None) -> None:
    """Loads the final weights of the stage before ``index`` unless the model already holds them."""
    if index == 0 or in_memory == index - 1:
        return
    previous = run.recipe.stages[index - 1]
    path = run.stage_folder(index - 1) / ckpt.FINAL_NAME
    if not path.exists():
        raise CheckpointError(f"stage {index + 1} {run.recipe.stages[index].name!r} starts from the final checkpoint "
                              f"of stage {index} {previous.name!r}, {path}, which does not exist; run that stage "
                              f"first (filterkit train RECIPE --stage {index})")
    ckpt.load_weights(model, path)


def _first_weights(run: Run, model: nn.Module, index: int, in_memory: int | None, init: str | Path | None) -> None:
    """Gives the model the weights stage ``index`` starts from: the trained modules of ``init`` (``--init``), else
    the previous stage's final weights (:func:`_start_weights`)."""
    if init is None:
        _start_weights(run, model, index, in_memory)
        return
    loaded = ckpt.load_trained_modules(model, init)
    if run.ctx.is_main:
        print(f"stage {index + 1} {run.recipe.stages[index].name!r} starts from {init}: {', '.join(loaded)}")


def _run_until_locked_in(run: Run, model: nn.Module, index: int, payload: dict | None, init: str | Path | None
                         ) -> dict[str, Any]:
    """:func:`~filterkit.train.loop.run_stage`, started again from the stage's first weights after each failed
    lock-in check while attempts remain (:mod:`filterkit.train.lock_in`).

    Raises:
        FilterkitError: every attempt failed its check.
    """
    spec, spent = run.recipe.stages[index], Tally()
    while True:
        try:
            return run_stage(run, model, index, resume_from=payload, spent=spent)
        except NotLockedIn as failed:
            attempt = (Tally.of(payload).attempt if payload is not None else spent.attempt) + 1
            where = f"stage {index + 1} {spec.name!r}, attempt {attempt} of {spec.lock_in.attempts}"
            if attempt >= spec.lock_in.attempts:
                raise FilterkitError(f"{where}: {failed}; every attempt failed: try another seed, or see "
                                     "docs/results.md, \"How reliably stage 1 locks in\"") from None
            if run.ctx.is_main:
                print(f"{where}: {failed}; starting it again from its first weights with another order of clips")
                ckpt.prune_step_checkpoints(run.stage_folder(index), 0)
            payload, spent = None, Tally(0, failed.wall_s, attempt)
            if index == 0:
                model.load_state_dict(build_model(run.recipe, run.ctx.device).state_dict())
            _first_weights(run, model, index, None, init)


def _checked_starts(run: Run, indices: list[int], resume: bool, init: str | Path | None, say
                    ) -> dict[int, dict | None]:
    """The newest checkpoint of each stage to resume from (None for each without ``resume``), and these and the
    previous stage's ``final.pt`` the first stage would start from checked against the recipe as it is now
    (:mod:`filterkit.train.recipe_changes`); of a finished stage that wrote its summary only the path, ``complete``
    and the ``summary``.

    Raises:
        RecipeError: a change of the recipe that the trained weights do not allow.
    """
    names, found = [s.name for s in run.recipe.stages], {}
    first = indices[0]
    previous = run.stage_folder(first - 1) / ckpt.FINAL_NAME if first > 0 else None
    for index in indices:
        payload = ckpt.find_resumable(run.stage_folder(index), log=say) if resume else None
        if index == first and payload is None and init is None and previous is not None and previous.exists():
            check_recipe_changes(ckpt.read_checkpoint(previous)["recipe"], run.recipe_yaml, names, first - 1, True,
                                 str(previous))
        if payload is not None:
            check_steps_left(run, index, payload)
            changes = check_recipe_changes(payload["recipe"], run.recipe_yaml, names, index, payload["complete"],
                                           payload["path"])
            if changes:
                say(f"note: {payload['path']} was trained with another recipe; the stage continues with the recipe "
                    f"as it is now: {'; '.join(changes)}")
            summary = _finished_summary(run.stage_folder(index)) if payload["complete"] else None
            if summary is not None:  # passed over: its weights are read again from the file
                payload = {"path": payload["path"], "complete": True, "summary": summary}
        found[index] = payload
    return found


def _finished_summary(folder: Path) -> dict[str, Any] | None:
    """The summary a finished stage wrote (``summary.json``), marked as passed over by ``--resume``; None when the
    run stopped between the stage's ``final.pt`` and its summary (a file that does not parse counts as missing)."""
    try:
        summary = json.loads((folder / "summary.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return {**summary, "resumed_complete": True}


@contextmanager
def _numerics(device: torch.device) -> Iterator[None]:
    """Deterministic algorithms on the CPU (a resumed run repeats the uninterrupted one bit for bit); on the GPU
    cuDNN's autotuning and TF32 matrix products instead (speed before bitwise repetition). Every setting is
    restored on exit."""
    saved = (torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled(),
             torch.backends.cudnn.benchmark, torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32)
    try:
        if device.type == "cpu":
            torch.use_deterministic_algorithms(True, warn_only=True)
        else:
            torch.backends.cudnn.benchmark = True
            torch.backends.cuda.matmul.allow_tf32 = True
            torch.backends.cudnn.allow_tf32 = True
        yield
    finally:
        torch.use_deterministic_algorithms(saved[0], warn_only=saved[1])
        benchmark, matmul_tf32, cudnn_tf32 = saved[2:]
        torch.backends.cudnn.benchmark, torch.backends.cudnn.allow_tf32 = benchmark, cudnn_tf32
        torch.backends.cuda.matmul.allow_tf32 = matmul_tf32


def train(recipe: Any, recipe_path: str | Path | None, *, stage: int | str | None = None, resume: bool = False,
          output: str | Path | None = None, init: str | Path | None = None) -> dict[str, Any]:
    """Trains a recipe's stages (the CLI's ``filterkit train RECIPE [--stage N] [--resume] [--output DIR]``).

    Runs alone or under ``torchrun`` (see :mod:`filterkit.train.distributed`).

    Args:
        recipe: the validated recipe (``filterkit.recipe.load_recipe``).
        recipe_path: the recipe file, for messages (may be None).
        stage: run only this stage: 1-based index or name; None runs all.
        resume: continue unfinished stages from their newest complete checkpoint, pass over finished ones.
        output: the output folder; default the recipe's ``output.dir``.
        init: a checkpoint (of any recipe) whose trained modules the first stage run starts from, instead of the
            previous stage's final checkpoint: an ablation trained from the full model's stage-1 weights
            (:func:`~filterkit.train.checkpoint.load_trained_modules`).

    Returns:
        ``{"output": str, "final_checkpoint": str, "stages": {name: summary}}``, each summary as
        :func:`~filterkit.train.loop.run_stage` returns it (``{"resumed_complete": True, ...}`` for a finished stage
        passed over, with the summary it wrote when it ran).

    Raises:
        RecipeError: a stage does not fit the model (frames, trainable modules, loss terms, batch size).
        CheckpointError: a checkpoint of another recipe; a stage folder with checkpoints and no ``resume``; the
            previous stage's final checkpoint is missing.
        FilterkitError: a non-finite loss with ``on_nonfinite: stop``.
    """
    recipe = _with_output(recipe, output)
    out = Path(recipe.output.dir)
    recipe_yaml = dump_recipe(recipe)
    ctx = dist.setup(recipe.device)
    try:
        run = Run(recipe, recipe_yaml, ckpt.recipe_hash(recipe_yaml), out, ctx)
        indices = select_stages(recipe.stages, stage)
        with _numerics(ctx.device):
            return _train_stages(run, recipe, indices, resume, init)
    except RecipeError as exc:  # the stage checks know the field, the caller knows the file
        raise exc.located(recipe_path) from None
    finally:
        dist.teardown(ctx)


def _train_stages(run: Run, recipe: Any, indices: list[int], resume: bool, init: str | Path | None) -> dict[str, Any]:
    """The loop of :func:`train` over the selected stages (its arguments and return value)."""
    ctx = run.ctx
    say = print if ctx.is_main else lambda _: None
    processes = dist.gather_objects((os.getpid(), socket.gethostname()), ctx)  # named in the folder's lock
    with ExitStack() as held:
        existed = dist.any_rank(ctx.is_main and run.output.is_dir(), ctx)  # rank 0's answer on every rank
        if existed:  # before the checks, which a run writing into the folder need not wait for
            _hold_output(run, held, processes)
        used = [i for i in indices if _has_checkpoints(run.stage_folder(i))]
        if used and not resume:  # before anything is written, so that the run's recipe.yaml stays its own
            raise CheckpointError(f"{run.stage_folder(used[0])} already holds checkpoints of stage {used[0] + 1}; "
                                  "pass --resume to continue it, or choose another --output")
        model = build_model(recipe, ctx.device)
        check_stages(run, model, indices)
        if not existed:  # only once the checks passed: a recipe that cannot train leaves nothing
            _hold_output(run, held, processes)
        return _train_checked_stages(run, model, recipe, indices, resume, init, say)


def _hold_output(run: Run, held: ExitStack, processes: list[tuple[int, str]]) -> None:
    """Rank 0 creates the output folder if needed and takes its writer lock (:func:`~filterkit.outputs.hold_folder`)
    for as long as ``held`` lasts; every rank calls it, and stops when rank 0 cannot, instead of waiting for it in
    the next collective operation.

    Raises:
        FilterkitError: the folder cannot be created, or another run holds it (on rank 0 that error itself).
    """
    refused = None
    if run.ctx.is_main:
        try:
            held.enter_context(hold_folder(output_folder(run.output, "output.dir"), processes))
        except FilterkitError as exc:
            refused = exc
    if dist.any_rank(refused is not None, run.ctx):
        raise refused or FilterkitError(f"{run.output}: rank 0 cannot write into the output folder (its error says "
                                        "why)")


def _train_checked_stages(run: Run, model: nn.Module, recipe: Any, indices: list[int], resume: bool,
                          init: str | Path | None, say) -> dict[str, Any]:
    """:func:`_train_stages` once the stages are checked and the output folder is held."""
    ctx = run.ctx
    summaries: dict[str, Any] = {}
    in_memory: int | None = None
    payloads = _checked_starts(run, indices, resume, init, say)
    started = indices[0] if payloads[indices[0]] is None else None
    if started is not None:  # an --init that does not fit, or a previous stage not trained, before anything is written
        _first_weights(run, model, started, None, init)
    if ctx.is_main:  # once the checkpoints it resumes are known to be of this recipe
        write_text_atomic(run.output / "recipe.yaml", run.recipe_yaml)
    for index in indices:
        payload, name = payloads[index], recipe.stages[index].name
        if payload is not None and "summary" in payload:
            ckpt.load_weights(model, payload["path"])
            summaries[name] = payload["summary"]
            say(f"stage {index + 1} {name!r}: finished in an earlier run ({payload['path']})")
            in_memory = index
            continue
        if payload is not None and payload["complete"]:  # killed after final.pt: its validation and summary
            say(f"stage {index + 1} {name!r}: finished in an earlier run that stopped before its summary; "
                "validating it")
        stage_init = init if index == indices[0] else None
        if payload is None and index != started:
            _first_weights(run, model, index, in_memory, stage_init)
        summaries[name] = _run_until_locked_in(run, model, index, payload, stage_init)
        in_memory = index
    if len(indices) == len(recipe.stages) and all(s.get("resumed_complete") for s in summaries.values()):
        say(f"every stage was finished in an earlier run: nothing to train in {run.output}")
    final = str(run.stage_folder(indices[-1]) / ckpt.FINAL_NAME)
    return {"output": str(run.output), "final_checkpoint": final, "stages": summaries}
