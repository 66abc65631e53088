"""What a stage-1 step costs at other frame sizes, batch sizes, view syntheses and memory formats: the trade-off
that chose the synthetic recipe's.

Times forward, backward and optimiser step of the recipe's first stage (``filterkit.bench.train_step``, random
clips) for every ``--sizes`` x ``--batches`` x ``--view-synthesis`` x ``--memory-formats`` setting, in rounds that
visit each in turn, so that a machine whose speed drifts (a shared CPU) slows them all alike. Prints the median
seconds per step and per clip. docs/results.md ("Frame size and batch", "Backward view synthesis") puts them beside
what stage 1 learns; docs/training.md ("Devices") the memory formats.

    PYTHONPATH=. python benchmarks/frame_size.py [--recipe R] [--sizes 64x128 96x192] [--batches 8 4]
        [--view-synthesis forward backward] [--memory-formats channels_last contiguous] [--rounds 4]
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import time
from pathlib import Path

import torch

from filterkit.arguments import parse_size, whole_number
from filterkit.bench.train_step import training_step
from filterkit.filter.build import build_filter
from filterkit.recipe import load_recipe

REPO = Path(__file__).resolve().parents[1]
STEPS_PER_ROUND = 3
MEMORY_FORMATS = {"channels_last": torch.channels_last, "contiguous": torch.contiguous_format}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", type=Path, default=REPO / "recipes" / "synthetic" / "mcds_vss.yaml")
    parser.add_argument("--sizes", type=parse_size, nargs="+", default=[(64, 128), (96, 192)], help="HxW")
    parser.add_argument("--batches", type=whole_number(1), nargs="+", default=[8, 4])
    parser.add_argument("--view-synthesis", nargs="+", default=["forward", "backward"],
                        choices=["forward", "backward"])
    parser.add_argument("--memory-formats", nargs="+", default=["channels_last"], choices=list(MEMORY_FORMATS),
                        help="of the weights (build_filter's is channels_last)")
    parser.add_argument("--rounds", type=whole_number(1), default=4)
    args = parser.parse_args()
    recipe = load_recipe(args.recipe)
    cpu = torch.device("cpu")
    settings = list(itertools.product(args.sizes, args.batches, args.view_synthesis, args.memory_formats))
    stages = {view: recipe.stages[0].model_copy(update={"view_synthesis": view}) for view in args.view_synthesis}
    models = {}
    for fmt in args.memory_formats:
        torch.manual_seed(recipe.seed)
        models[fmt] = build_filter(recipe.model).to(memory_format=MEMORY_FORMATS[fmt])
    steps = {(size, batch, view, fmt): training_step(models[fmt], stages[view], 0, size, batch, cpu, None,
                                                     batch_field="--batches")
             for size, batch, view, fmt in settings}
    for step in steps.values():  # warm-up
        step()
    seconds: dict = {setting: [] for setting in settings}
    for _ in range(args.rounds):
        for setting in settings:
            start = time.perf_counter()
            for _ in range(STEPS_PER_ROUND):
                steps[setting]()
            seconds[setting].append((time.perf_counter() - start) / STEPS_PER_ROUND)
    stage = recipe.stages[0]
    print(f"{args.recipe.name} stage 1 ({stage.name}, {len(stage.frames)} frames), {torch.get_num_threads()} "
          f"threads, median of {args.rounds} rounds of {STEPS_PER_ROUND} steps\n")
    print("| frames | batch | view synthesis | weights | s per step | s per clip |\n|---|---:|---|---|---:|---:|")
    for setting in settings:
        (H, W), batch, view, fmt = setting
        s = statistics.median(seconds[setting])
        print(f"| {H}x{W} | {batch} | {view} | {fmt} | {s:.3f} | {s / batch:.3f} |")


if __name__ == "__main__":
    main()
