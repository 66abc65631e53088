"""How well a flow field on a coarse grid can represent the residual (object) flow at all.

The residual flow decoder predicts its flow on the state grid and the filter upsamples it bilinearly to the image
(``filterkit.geometry.upsample_flow``), so its end-point error on moving pixels is bounded below by what the
grid can express. For held-out frame pairs of a recipe's data with ground-truth residual flow, prints the EPE on
moving pixels (``filterkit.metrics.motion.FlowEPE``) of: zero flow (the reference of the main table), and the ground
truth itself average-pooled to each stride and upsampled back: one field that grid can hold, so a decoder at that
stride can do at least as well. If the pooled ground truth at the state's stride is far below zero flow, a
decoder that stays at zero is limited by what it learned, not by its grid. docs/results.md quotes the table.

    PYTHONPATH=. python benchmarks/residual_flow_bound.py [--recipe R] [--strides 8 4 2] [--batches 8]
"""

from __future__ import annotations

import argparse

import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader

from filterkit.data.sample import collate_clips
from filterkit.geometry import upsample_flow
from filterkit.metrics.motion import FlowEPE
from filterkit.recipe import load_recipe
from filterkit.registry import build
from filterkit.train.data import build_dataset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="recipes/synthetic/mcds_vss.yaml")
    parser.add_argument("--strides", type=int, nargs="+", default=(8, 4, 2))
    parser.add_argument("--batches", type=int, default=8, help="validation batches of 8 frame pairs")
    args = parser.parse_args()
    recipe = load_recipe(args.recipe)
    data = build_dataset(recipe.data, recipe.data.val_split, [-1, 0], recipe.seed, False)
    teacher = build("flow_teachers", "ground_truth", {"kind": "residual_flow"})
    loader = DataLoader(data, batch_size=8, shuffle=True, generator=torch.Generator().manual_seed(0),
                        collate_fn=collate_clips)
    meters = {"zero flow": FlowEPE(), **{f"ground truth pooled to stride {s}": FlowEPE() for s in args.strides}}
    moving = []
    for _, clip in zip(range(args.batches), loader):
        truth = teacher(clip.images[:, 0], clip.images[:, 1], clip=clip, pair=(0, 1))
        mask = clip.moving[:, 1]
        moving.append(mask.float().mean())
        meters["zero flow"].update(torch.zeros_like(truth), truth, mask)
        for s in args.strides:
            coarse = F.avg_pool2d(truth, s) / s  # in pixels of the stride-s grid
            meters[f"ground truth pooled to stride {s}"].update(upsample_flow(coarse, truth.shape[-2:]), truth, mask)
    print(f"{len(moving) * 8} frame pairs of {args.recipe}'s {recipe.data.val_split} split, "
          f"{100 * float(torch.stack(moving).mean()):.1f}% of their pixels moving")
    print("| flow | EPE on moving pixels (px) |\n|---|---:|")
    for name, meter in meters.items():
        print(f"| {name} | {meter.compute()['epe_moving']:.3f} |")


if __name__ == "__main__":
    main()
