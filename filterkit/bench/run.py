"""``filterkit bench``: parameters, time per frame and FPS of every module of a filter and of the whole filter, the
per-frame baseline beside it, and peak memory (paper, appendix tables of throughput and inference speed).

Protocol: as the paper's (appendix "Evaluation Metrics"), the filter runs online over clips of 6 frames, here of
random images at the given size with randomly initialised weights (speed does not depend on the weights); where the
paper averages over 200 sequences, each figure is the median over ``repeats`` clips after ``warmup`` clips, per
frame of the clip, CUDA-synchronised. The per-frame baseline is
the same image encoder and segmentation decoder run on every frame without the filter.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import torch
from pydantic import BaseModel

from filterkit.bench.memory import peak_memory
from filterkit.bench.timing import (
    COMPENSATION_NAMES,
    ModuleTimer,
    median_ms_per_frame,
    module_ms_per_frame,
    run_filter,
    run_per_frame,
    synchronizer,
    timed_modules,
)
from filterkit.bench.train_step import random_clip, training_step
from filterkit.environment import cpu_name
from filterkit.errors import FilterkitError, FrameSizeError
from filterkit.filter.build import build_filter
from filterkit.filter.frame_size import frame_size_problem
from filterkit.filter.summary import count_parameters, parameters_text
from filterkit.outputs import plugin_prints_to_stderr
from filterkit.recipe import load_recipe
from filterkit.train.distributed import pick_device
from filterkit.train.start_checks import stage_teacher

CLIP_FRAMES = 6

#: Table order of the modules, as in the paper's appendix tables.
ROW_ORDER = ("image_encoder", "motion_encoder", "motion_update", "ego_motion_decoder", "depth_decoder",
             COMPENSATION_NAMES["ego"], "residual_flow_decoder", COMPENSATION_NAMES["object"], "feature_fusion",
             "segmentation_decoder")


def _compile(model: torch.nn.Module) -> None:
    """Replaces every paper module by its ``torch.compile``-d version in place (the warps stay eager)."""
    qualified = {id(m): name for name, m in model.named_modules()}
    for module in model.paper_modules().values():
        parent, _, attribute = qualified[id(module)].rpartition(".")
        setattr(model.get_submodule(parent), attribute, torch.compile(module))


def bench(recipe: BaseModel | str | Path, *, device: str = "cpu", size: tuple[int, int] = (256, 512),
          repeats: int = 5, warmup: int = 2, compile: bool = False, training: bool = True,
          train_batch: int | None = None, threads: int | None = None, seed: int = 0) -> dict[str, Any]:
    """Measures a recipe's filter.

    Args:
        recipe: a recipe or its path.
        device: ``cpu`` | ``cuda`` | ``auto``.
        size: ``(H, W)`` of the frames, multiples of the filter's stride.
        repeats: timed clips per figure (the median is reported).
        warmup: untimed clips before timing (more are needed with ``compile``).
        compile: time the paper modules compiled with ``torch.compile``.
        training: also measure one training step of each stage on a random batch: its peak memory (the first
            step, which also warms up) and its wall time (the median of ``repeats`` more, drawing the batch
            included).
        train_batch: clips per training step; default each stage's ``batch_size``.
        threads: intra-op CPU threads during the run (``torch.set_num_threads``); default as set.
        seed: seed of the random weights and inputs.

    Returns:
        A JSON-ready dict: ``modules`` (name -> ``{"params", "ms", "fps"}`` in table order, modules the filter
        lacks left out, ``ms`` and ``fps`` None for one that does not run at inference), ``filter`` and
        ``per_frame`` (``{"params", "ms", "fps"}``), ``ratio`` (filter ms / per-frame ms), ``unattributed_ms`` (the
        time of the hooked run outside the timed modules, e.g. the intrinsics scaling), ``memory`` (``inference``),
        ``training`` (stage name -> ``{"batch", "ms", "peak_mib", "increase_mib"}``, or with ``not_measured`` the
        reason and None for the figures), and the set-up (``device``, ``size``...).

    Raises:
        FilterkitError: the size is not a multiple of the filter's stride.
    """
    source = str(recipe) if isinstance(recipe, str | Path) else None
    recipe = load_recipe(recipe) if source else recipe
    previous_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        return _bench(recipe, source, device=device, size=size, repeats=repeats, warmup=warmup, compile=compile,
                      training=training, train_batch=train_batch, seed=seed)
    finally:
        torch.set_num_threads(previous_threads)


def _bench(recipe: BaseModel, source: str | None, *, device: str, size: tuple[int, int], repeats: int, warmup: int,
           compile: bool, training: bool, train_batch: int | None, seed: int) -> dict[str, Any]:
    torch.manual_seed(seed)
    dev = pick_device(device)
    model = build_filter(recipe.model).to(dev).eval()
    H, W = size
    problem = frame_size_problem((H, W), model.stride)
    if problem:
        raise FilterkitError(f"--size {problem}")
    timed = timed_modules(model, [s.name for s in recipe.model.predict])
    params = {name: count_parameters(m) for name, m in timed.items()}
    if compile:
        _compile(model)
    sync = synchronizer(dev)
    clip = torch.rand(1, CLIP_FRAMES, 3, H, W, device=dev)
    K = random_clip(1, 1, size, 1, dev).K

    def phase(text: str) -> None:  # on stderr: the table or the JSON on stdout stays as it is
        print(f"bench: {text}", file=sys.stderr, flush=True)

    def run() -> None:
        run_filter(model, clip, K)

    def baseline() -> None:
        run_per_frame(model, clip)

    phase(f"{H}x{W}, {CLIP_FRAMES}-frame clips, {warmup} warm-up and {repeats} timed runs of each measure")
    try:
        if compile:
            phase("compiling")
            run()  # compiles: the memory of inference, not of Dynamo and Inductor
        inference_memory = peak_memory(run, dev)  # before the allocator holds the memory of the timed runs
    except (RuntimeError, ValueError) as error:  # a padding wider than a state grid of one row, a pyramid too deep
        if isinstance(error, FilterkitError) and not isinstance(error, FrameSizeError):
            raise  # a plugin's broken contract says so itself
        raise FilterkitError(f"--size {H}x{W}: the filter does not run on frames of this size (a state grid of "
                             f"{H // model.stride}x{W // model.stride}): {error}") from None
    timer = ModuleTimer(timed_modules(model, [s.name for s in recipe.model.predict]), sync)  # the compiled ones
    phase("timing each module")
    module_ms, outside_ms = module_ms_per_frame(timer, run, CLIP_FRAMES, repeats=repeats, warmup=warmup)
    phase("timing the filter")
    filter_ms = median_ms_per_frame(run, CLIP_FRAMES, sync, repeats=repeats, warmup=warmup)
    phase("timing the per-frame model")
    per_frame_ms = median_ms_per_frame(baseline, CLIP_FRAMES, sync, repeats=repeats, warmup=warmup)
    order = [n for n in ROW_ORDER if n in params] + [n for n in params if n not in ROW_ORDER]
    per_frame_params = params["image_encoder"] + params["segmentation_decoder"]
    result: dict[str, Any] = {
        "recipe": source, "device": str(dev), "device_name": _device_name(dev), "threads": torch.get_num_threads(),
        "size": [H, W], "clip_frames": CLIP_FRAMES, "repeats": repeats, "warmup": warmup, "compile": compile,
        "modules": {n: {"params": params[n], "ms": module_ms.get(n), "fps": _fps(module_ms.get(n))} for n in order},
        "filter": {"params": count_parameters(model), "ms": filter_ms, "fps": _fps(filter_ms)},
        "per_frame": {"params": per_frame_params, "ms": per_frame_ms, "fps": _fps(per_frame_ms)},
        "ratio": filter_ms / per_frame_ms,
        "unattributed_ms": outside_ms,
        "memory": {"inference": inference_memory},
        "training": {},
    }
    if training:
        field = "--train-batch" if train_batch else None
        for index, stage in enumerate(recipe.stages):
            batch = train_batch or stage.batch_size
            try:
                teacher = stage_teacher(stage, dev, f"stages.{index}")
            except FilterkitError as error:  # e.g. the weights of a RAFT teacher not downloaded: the rest is measured
                result["training"][stage.name] = {"batch": batch, "ms": None, "peak_mib": None, "increase_mib": None,
                                                  "not_measured": str(error)}
                continue
            phase(f"the training step of stage {index + 1} {stage.name!r}, batch {batch}: memory, then time")
            step = training_step(model, stage, index, size, batch, dev, teacher, field)
            memory = peak_memory(step, dev)
            ms = median_ms_per_frame(step, 1, sync, repeats=repeats, warmup=0)
            result["training"][stage.name] = {"batch": batch, "ms": ms, **memory}
    return result


def _device_name(device: torch.device) -> str:
    return torch.cuda.get_device_name(device) if device.type == "cuda" else cpu_name()


def _fps(ms: float | None) -> float | None:
    return 1000.0 / ms if ms else None  # None: the module did not run (or too fast for the clock)


def _number(value: float | None, digits: int) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def format_table(result: dict[str, Any]) -> str:
    """The measurements as Markdown tables, like the paper's appendix tables."""
    H, W = result["size"]
    lines = [f"{result['device_name']} ({result['device']}, {result['threads']} threads), {H}x{W}, clips of "
             f"{result['clip_frames']} frames, median of {result['repeats']}" + (", torch.compile" if result["compile"]
                                                                                 else ""),
             "", "| module | params | ms / frame | FPS |", "| --- | ---: | ---: | ---: |"]
    for name, row in result["modules"].items():
        lines.append(f"| {name.replace('_', ' ')} | {parameters_text(row['params'])} | {_number(row['ms'], 2)} | "
                     f"{_number(row['fps'], 1)} |")
    f, p = result["filter"], result["per_frame"]
    lines += [f"| (not in a module) | | {result['unattributed_ms']:.2f} | |",
              f"| **filter** | {parameters_text(f['params'])} | {f['ms']:.2f} | {f['fps']:.1f} |",
              f"| per-frame (encoder + decoder) | {parameters_text(p['params'])} | {p['ms']:.2f} | {p['fps']:.1f} |",
              "", f"filter / per-frame: {result['ratio']:.2f}x" + ("; – : not run at inference" if any(
                  row["ms"] is None for row in result["modules"].values()) else ""), ""]
    inference = result["memory"]["inference"]
    lines += ["| peak memory | MiB | increase MiB |", "| --- | ---: | ---: |",
              f"| inference (one clip) | {_number(inference['peak_mib'], 0)} | "
              f"{_number(inference['increase_mib'], 0)} |"]
    if result["training"]:
        lines += ["", "| training step | batch | s / step | peak MiB | increase MiB |",
                  "| --- | ---: | ---: | ---: | ---: |"]
        for name, m in result["training"].items():
            seconds = None if m["ms"] is None else m["ms"] / 1000.0
            lines.append(f"| {name} | {m['batch']} | {_number(seconds, 3)} | {_number(m['peak_mib'], 0)} | "
                         f"{_number(m['increase_mib'], 0)} |")
    lines += [f"\n{name}: not measured: {m['not_measured']}" for name, m in result["training"].items()
              if "not_measured" in m]
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    """``filterkit bench``: prints the tables (or JSON; what the plugins print then goes to stderr)."""
    with plugin_prints_to_stderr(args.json):
        result = bench(args.recipe, device=args.device, size=args.size, repeats=args.repeats, warmup=args.warmup,
                       compile=args.compile, training=not args.no_training, train_batch=args.train_batch,
                       threads=args.threads)
    print(json.dumps(result, indent=2, allow_nan=False) if args.json else format_table(result))
    return 0
