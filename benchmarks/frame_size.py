"""What a stage-1 step costs at other frame sizes and batch sizes: the trade-off that chose the synthetic recipe's.

Times forward, backward and optimiser step of the recipe's first stage (``filterkit.bench.train_step``, random
clips) for every ``--sizes`` x ``--batches`` pair, in rounds that visit each pair in turn, so that a machine whose
speed drifts (a shared CPU) slows them all alike. Prints the median seconds per step and per clip.
docs/results.md ("Frame size and batch") puts them beside what stage 1 learns in as many steps.

    PYTHONPATH=. python benchmarks/frame_size.py [--recipe R] [--sizes 64x128 96x192] [--batches 8 4] [--rounds 4]
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import time
from pathlib import Path

import torch

from filterkit.bench.train_step import training_step
from filterkit.filter.build import build_filter
from filterkit.recipe import load_recipe

REPO = Path(__file__).resolve().parents[1]
STEPS_PER_ROUND = 3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", type=Path, default=REPO / "recipes" / "synthetic" / "mcds_vss.yaml")
    parser.add_argument("--sizes", nargs="+", default=["64x128", "96x192"], help="HxW")
    parser.add_argument("--batches", type=int, nargs="+", default=[8, 4])
    parser.add_argument("--rounds", type=int, default=4)
    args = parser.parse_args()
    recipe = load_recipe(args.recipe)
    stage, cpu = recipe.stages[0], torch.device("cpu")
    pairs = [(tuple(int(v) for v in size.split("x")), batch) for size, batch in itertools.product(args.sizes,
                                                                                                  args.batches)]
    torch.manual_seed(recipe.seed)
    model = build_filter(recipe.model)
    for size, batch in pairs:  # warm-up
        training_step(model, stage, 0, size, batch, cpu)
    seconds: dict = {pair: [] for pair in pairs}
    for _ in range(args.rounds):
        for size, batch in pairs:
            start = time.perf_counter()
            for _ in range(STEPS_PER_ROUND):
                training_step(model, stage, 0, size, batch, cpu)
            seconds[(size, batch)].append((time.perf_counter() - start) / STEPS_PER_ROUND)
    print(f"{args.recipe.name} stage 1 ({stage.name}, {len(stage.frames)} frames), {torch.get_num_threads()} "
          f"threads, median of {args.rounds} rounds of {STEPS_PER_ROUND} steps\n")
    print("| frames | batch | s per step | s per clip |\n|---|---:|---:|---:|")
    for (H, W), batch in pairs:
        s = statistics.median(seconds[((H, W), batch)])
        print(f"| {H}x{W} | {batch} | {s:.3f} | {s / batch:.3f} |")


if __name__ == "__main__":
    main()
