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

The last table asks what the road users (people, riders and vehicles) cost, by sequence: the abs-rel with their
pixels given the true depth (the image's scale taken from the other pixels), without their pixels, and with their
depth replaced by that of their ground contact (:func:`ground_contact`), their pixels found by the labels or by the
model's own segmentation, beside the same contact rule applied to the true depth (what the rule itself costs);
and, for comparison, the depth averaged in inverse depth with that of the mirrored image, mirrored back (monodepth's
post-processing, without its ramps at the borders).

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
from filterkit.metrics.depth import DepthMetrics, median
from filterkit.train.data import build_dataset
from filterkit.train.rollout import FULL_RES

DEPTH_RANGES = ((0, 5), (5, 10), (10, 20), (20, 40), (40, 100))
ROAD = CLASS_NAMES.index("road")
ROAD_USERS = tuple(CLASS_NAMES.index(c) for c in ("person", "rider", "car", "truck", "bus", "motorcycle", "bicycle"))
GROUND = tuple(CLASS_NAMES.index(c) for c in ("road", "sidewalk", "terrain"))


def median_scales(pred: torch.Tensor, gt: torch.Tensor, keep: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """``median(gt) / median(pred)`` over each image's ``keep`` pixels with true depth in ``(lo, hi)``, ``(B,)``, as
    ``filterkit eval`` scales them (:class:`~filterkit.metrics.depth.DepthMetrics`; every image needs such a pixel)."""
    meter = DepthMetrics(lo, hi)
    meter.update(pred, gt, keep)
    return torch.tensor(meter.ratios, dtype=pred.dtype)


def median_scaled(pred: torch.Tensor, gt: torch.Tensor, keep: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """``pred`` times its :func:`median_scales`, clamped to ``[lo, hi]``."""
    return (pred * median_scales(pred, gt, keep, lo, hi).view(-1, 1, 1, 1)).clamp(lo, hi)


def ground_plane(depth: torch.Tensor, ground: torch.Tensor, iterations: int = 5) -> torch.Tensor:
    """``(a, b)`` of the line ``1 / D = a v + b`` through the inverse depth of the ``ground`` pixels of one image
    ``(H, W)`` against their row ``v``: the ground plane seen from a level camera. Least squares, then reweighted by
    Huber weights at 1.5 robust standard deviations (1.4826 median absolute residuals), so that pixels wrongly
    labelled ground count less."""
    rows = torch.arange(depth.shape[0], dtype=depth.dtype).view(-1, 1).expand_as(depth)[ground]
    A, inverse = torch.stack((rows, torch.ones_like(rows)), 1), 1.0 / depth[ground]
    weight = torch.ones_like(inverse)
    for _ in range(iterations + 1):
        line = torch.linalg.lstsq(A * weight.sqrt()[:, None], (inverse * weight.sqrt())[:, None]).solution.flatten()
        residual = (A @ line - inverse).abs()
        weight = 1.0 / (residual / (1.5 * 1.4826 * residual.median().clamp(min=1e-12))).clamp(min=1.0)
    return line


def ground_contact(depth: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """``depth`` ``(B, 1, H, W)`` with the road users of ``labels`` ``(B, 1, H, W)`` standing on the ground: every
    pixel of a vertical run of road-user pixels takes the depth of the :func:`ground_plane` (fitted to the same
    depth map) at the lower edge of the run's lowest pixel. Images with fewer than 20 ground pixels keep their
    depth, and so do runs whose contact would lie at or above the horizon."""
    out = depth.clone()
    users, H = torch.isin(labels[:, 0], torch.tensor(ROAD_USERS)), depth.shape[-2]
    rows = torch.arange(H).view(1, H, 1).expand_as(users)
    below = torch.where(users, H, rows).flip(1).cummin(1).values.flip(1)  # the first row at or below that is no user
    for b, ground in enumerate(torch.isin(labels[:, 0], torch.tensor(GROUND))):
        if ground.sum() < 20:
            continue
        a, c = ground_plane(depth[b, 0].double(), ground)
        inverse = a * (below[b] - 0.5) + c
        stand = users[b] & (inverse > 0)
        out[b, 0][stand] = (1.0 / inverse[stand]).to(depth.dtype)
    return out


def road_user_rows(pred: torch.Tensor, mirrored: torch.Tensor, own: torch.Tensor, gt: torch.Tensor, label: torch.Tensor,
                   keep: torch.Tensor, sequence: torch.Tensor, lo: float, hi: float) -> None:
    """Prints the table of what the road users cost (module docstring), by sequence."""
    users = torch.isin(label, torch.tensor(ROAD_USERS))
    others = keep & ~users
    true_users = torch.where(users, gt / median_scales(pred, gt, others, lo, hi).view(-1, 1, 1, 1), pred)
    rows = {"as predicted": (pred, keep), "road users given the true depth": (true_users, keep),
            "without the road users": (pred, others),
            "road users at their ground contact, from the labels": (ground_contact(pred, label), keep),
            "road users at their ground contact, from its own segmentation": (ground_contact(pred, own), keep),
            "the true depth with its road users at their ground contact": (ground_contact(gt, label), keep),
            "averaged with the mirrored image's": (2.0 / (1.0 / pred + 1.0 / mirrored), keep)}
    sequences = sequence.unique().tolist()
    print(f"\n| depth ({len(gt)} frames) | all | " + " | ".join(f"sequence {s}" for s in sequences) + " |")
    print("|---|---:|" + "---:|" * len(sequences))
    shares = [users[keep].float().mean()] + [users[sequence == s][keep[sequence == s]].float().mean()
                                             for s in sequences]
    print("| share of road users | " + " | ".join(f"{v:.3f}" for v in shares) + " |")
    for name, (depth, valid) in rows.items():
        error = (median_scaled(depth, gt, valid, lo, hi) - gt).abs() / gt
        image = torch.stack([e[k].mean() for e, k in zip(error, valid)])
        means = [image.mean()] + [image[sequence == s].mean() for s in sequences]
        print(f"| {name} | " + " | ".join(f"{v:.3f}" for v in means) + " |")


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
    preds, mirrored_preds, segmentations, gts, labels = [], [], [], [], []
    for clip in loader:
        features = model.encode(clip.images[:, 0])
        preds.append(model.estimate_depth(features.h, features, (FULL_RES,)).depth[FULL_RES])
        segmentations.append(model.decode_segmentation(features.h, features).argmax(1, keepdim=True))
        mirrored = model.encode(clip.images[:, 0].flip(-1))
        mirrored_preds.append(model.estimate_depth(mirrored.h, mirrored, (FULL_RES,)).depth[FULL_RES].flip(-1))
        gts.append(clip.depth[:, 0])
        labels.append(clip.labels[:, 0].unsqueeze(1))
    gt, label = torch.cat(gts), torch.cat(labels)
    keep = (gt > model.min_depth) & (gt < model.max_depth)
    rows = {"model": torch.cat(preds), "prior": training_layout_prior(recipe).expand_as(gt)}
    scaled = {k: median_scaled(v, gt, keep, model.min_depth, model.max_depth) for k, v in rows.items()}
    error = {k: (v - gt).abs() / gt for k, v in scaled.items()}
    total = error["model"][keep].sum()
    print(f"{len(gt)} frames: abs-rel {error['model'][keep].mean():.3f}, layout prior {error['prior'][keep].mean():.3f}")
    factor = median(median_scales(rows["model"], gt, keep, model.min_depth, model.max_depth))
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
        road_user_rows(rows["model"], torch.cat(mirrored_preds), torch.cat(segmentations), gt, label, keep, sequence,
                       model.min_depth, model.max_depth)


if __name__ == "__main__":
    main()
