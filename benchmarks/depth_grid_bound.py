"""How well a depth map known only on a coarse grid can score at all: the ground truth pooled and upsampled.

The depth decoder of the paper's table reads the state at stride 8 and upsamples it by nearest neighbours, block by
block; only its learned convolutions can draw edges finer than the grid. For held-out frames of a recipe's data,
prints the median-scaled abs-rel and delta<1.25 (``filterkit.metrics.depth.DepthMetrics``, as ``filterkit eval``
scores) of the ground-truth disparity average-pooled to each stride and upsampled back, by nearest neighbours and
bilinearly. A depth decoder that only upsamples its grid scores no better than the nearest-neighbour row of its
stride. docs/results.md quotes the table.

    PYTHONPATH=. python benchmarks/depth_grid_bound.py [--recipe R] [--strides 2 4 8] [--batches 12]
"""

from __future__ import annotations

import argparse

import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader

from filterkit.arguments import whole_number
from filterkit.data.sample import collate_clips
from filterkit.metrics.depth import DepthMetrics
from filterkit.recipe import load_recipe
from filterkit.train.data import build_dataset


def pooled(disp: torch.Tensor, stride: int, mode: str) -> torch.Tensor:
    """``disp`` average-pooled to ``stride`` and upsampled back to its size with ``mode``."""
    coarse = F.avg_pool2d(disp, stride)
    options = {} if mode == "nearest" else {"align_corners": False}
    return F.interpolate(coarse, size=disp.shape[-2:], mode=mode, **options)


@torch.no_grad()
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="recipes/synthetic/mcds_vss.yaml")
    parser.add_argument("--strides", type=whole_number(1), nargs="+", default=(2, 4, 8))
    parser.add_argument("--batches", type=whole_number(1), default=12, help="validation batches of 16 frames")
    args = parser.parse_args()
    recipe = load_recipe(args.recipe)
    lo, hi = recipe.model.min_depth, recipe.model.max_depth
    data = build_dataset(recipe.data, recipe.data.val_split, [0], recipe.seed, False)
    loader = DataLoader(data, batch_size=16, shuffle=True, generator=torch.Generator().manual_seed(0),
                        collate_fn=collate_clips)
    gt = torch.cat([clip.depth[:, 0] for _, clip in zip(range(args.batches), loader)])
    disp = 1 / gt.clamp(lo, hi)
    print(f"{len(gt)} frames of {recipe.data.dataset.name}, {tuple(gt.shape[-2:])}")
    print("| stride | upsampling | depth abs-rel | delta<1.25 |")
    print("|---:|---|---:|---:|")
    for stride in args.strides:
        for mode in ("nearest", "bilinear"):
            meter = DepthMetrics(lo, hi)
            meter.update(1 / pooled(disp, stride, mode), gt)
            result = meter.compute()
            print(f"| {stride} | {mode} | {result['abs_rel']:.3f} | {result['delta1']:.3f} |")


if __name__ == "__main__":
    main()
