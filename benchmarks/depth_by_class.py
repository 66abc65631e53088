"""Where a stage-1 model's depth error lies: median-scaled abs-rel per semantic class and per depth range.

Takes the per-frame depth of a checkpoint (the depth decoder on the frame's own features, full resolution) on
validation frames, median-scaled per image over the ground truth in ``(min_depth, max_depth)`` as ``filterkit
eval`` scales it, beside the layout prior of the training set. Errors are averaged over the pixels of a group (the
evaluation averages each image first), so the total differs a little from the evaluation's. For each class and depth range
it prints the share of the pixels, the abs-rel of the model and of the prior, the class's share of the model's
total error, and the mean log ratio of scaled prediction to ground truth (> 0: too far). The last rows score the
road alone with a scale fitted to the road: what remains of the road's error once the image's scale is right; on
the synthetic scenes, a last line gives the mean image abs-rel of each validation sequence. The line after the
total gives the depth's own scale: the median over the frames of the median-scaling factor, and the share of pixels
the model puts within twice ``min_depth``, where the decoder's sigmoid flattens and median scaling cannot bring them
nearer.

    PYTHONPATH=. python benchmarks/depth_by_class.py CHECKPOINT [--frames 192]
"""

from __future__ import annotations

import argparse

import torch
from torch.utils.data import DataLoader, Subset

from filterkit.api import load_model
from filterkit.data.labels import CLASS_NAMES
from filterkit.data.sample import collate_clips
from filterkit.eval.run import training_layout_prior
from filterkit.train.data import build_dataset
from filterkit.train.rollout import FULL_RES

DEPTH_RANGES = ((0, 5), (5, 10), (10, 20), (20, 40), (40, 100))
ROAD = CLASS_NAMES.index("road")


def median_scales(pred: torch.Tensor, gt: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """``median(gt) / median(pred)`` over each image's ``keep`` pixels, ``(B,)``."""
    return torch.stack([g[k].median() / p[k].median() for p, g, k in zip(pred, gt, keep)])


def median_scaled(pred: torch.Tensor, gt: torch.Tensor, keep: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """``pred`` times its :func:`median_scales`, clamped to ``[lo, hi]``."""
    return (pred * median_scales(pred, gt, keep).view(-1, 1, 1, 1)).clamp(lo, hi)


@torch.no_grad()
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--frames", type=int, default=192, help="validation frames, drawn at random")
    args = parser.parse_args()
    model, recipe, _ = load_model(args.checkpoint, device="cpu")
    data = build_dataset(recipe.data, recipe.data.val_split, [0], recipe.seed, False)
    drawn = torch.randperm(len(data), generator=torch.Generator().manual_seed(0))[:args.frames]
    loader = DataLoader(Subset(data, drawn.tolist()), batch_size=16, collate_fn=collate_clips)
    preds, gts, labels = [], [], []
    for clip in loader:
        features = model.encode(clip.images[:, 0])
        preds.append(model.estimate_depth(features.h, features, (FULL_RES,)).depth[FULL_RES])
        gts.append(clip.depth[:, 0])
        labels.append(clip.labels[:, 0].unsqueeze(1))
    gt, label = torch.cat(gts), torch.cat(labels)
    keep = (gt > model.min_depth) & (gt < model.max_depth)
    rows = {"model": torch.cat(preds), "prior": training_layout_prior(recipe).expand_as(gt)}
    scaled = {k: median_scaled(v, gt, keep, model.min_depth, model.max_depth) for k, v in rows.items()}
    error = {k: (v - gt).abs() / gt for k, v in scaled.items()}
    total = error["model"][keep].sum()
    print(f"{len(gt)} frames: abs-rel {error['model'][keep].mean():.3f}, layout prior {error['prior'][keep].mean():.3f}")
    factor = median_scales(rows["model"], gt, keep).median()
    near = (rows["model"] < 2 * model.min_depth).float().mean()
    print(f"the depth's own scale: median-scaling factor {factor:.1f}, share of pixels within 2 min_depth {near:.3f}")
    print("| pixels | share | abs-rel | prior abs-rel | share of the error | mean log(pred / gt) |")
    print("|---|---:|---:|---:|---:|---:|")
    groups = {CLASS_NAMES[c]: label == c for c in label[keep].unique().tolist() if c < len(CLASS_NAMES)}
    groups.update({f"depth {lo}-{hi} m": (gt >= lo) & (gt < hi) for lo, hi in DEPTH_RANGES})
    for name, pixels in groups.items():
        m = pixels & keep
        if m.sum() < 100:
            continue
        print(f"| {name} | {m.sum() / keep.sum():.3f} | {error['model'][m].mean():.3f} | {error['prior'][m].mean():.3f} "
              f"| {error['model'][m].sum() / total:.3f} | {(scaled['model'][m] / gt[m]).log().mean():+.3f} |")
    road = (label == ROAD) & keep
    has_road = road.flatten(1).any(1)
    for name, pred in rows.items():
        fitted = median_scaled(pred[has_road], gt[has_road], road[has_road], model.min_depth, model.max_depth)
        err = ((fitted - gt[has_road]).abs() / gt[has_road])[road[has_road]].mean()
        print(f"road scaled by the road alone, {name}: abs-rel {err:.3f}")
    if hasattr(data, "items"):  # the synthetic scenes: (sequence, anchor) of every item
        sequence = torch.tensor([data.items[i][0] for i in drawn.tolist()])
        image = torch.stack([e[k].mean() for e, k in zip(error["model"], keep)])
        print("by sequence, the mean image abs-rel (as the evaluation averages) over its frames: " + ", ".join(
            f"{s} {image[sequence == s].mean():.3f}" for s in sequence.unique().tolist()))


if __name__ == "__main__":
    main()
