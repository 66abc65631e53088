"""How fast stage 1 of a recipe learns depth and ego-motion: validation numbers every few steps.

Trains the first stage of a recipe (its losses, frames, batch size, optimiser, learning-rate schedule over the
probe's steps and gradient clipping) and prints, every ``--every`` steps, one row: held-out depth abs-rel and
delta<1.25 (median-scaled), mIoU, and for the pose of the first frame pair of each validation clip the correlation
with the ground truth and the standard deviation over the clips of the forward translation ``tz`` and the yaw ``ry``;
and the depth's own scale: the median over the anchors of the median-scaling factor ``median(gt) / median(pred)``,
and the share of pixels the model puts at its nearest depth ``D_min`` (within 5%), which median scaling cannot
bring nearer.
A pose head that predicts the same motion for every input shows a yaw deviation far below the ground truth's and a
correlation near zero; depth then stops improving. Nothing is written besides the table; docs/results.md quotes it.

``--supervised-depth`` replaces the view synthesis (eqs. 2-3, and with it the pose's only signal) by the SILog loss
of supervised depth networks against the true depth, at the photometric term's weight: what the recipe's depth
decoder and encoder learn in the same steps from a perfect signal, a reference for what the self-supervised loss
can reach.

    OMP_NUM_THREADS=1 PYTHONPATH=. python benchmarks/geometry_probe.py RECIPE [--steps N] [--every K]
        [--supervised-depth]
"""

from __future__ import annotations

import argparse
import time

import torch
from torch.utils.data import DataLoader

from filterkit.arguments import whole_number
from filterkit.data.sample import collate_clips
from filterkit.geometry.pose import pose_mat_to_vec
from filterkit.metrics.depth import DepthMetrics
from filterkit.metrics.motion import relative_poses
from filterkit.recipe import load_recipe
from filterkit.train.data import build_dataset
from filterkit.train.engine import build_model
from filterkit.train.objectives import TERMS, StageObjective
from filterkit.train.rollout import FULL_RES, Rollout
from filterkit.train.stages import build_optimizer, build_scheduler, descend, freeze, set_modes, weighted_loss
from filterkit.train.validate import validate

POSE_TERMS = {"tz": 2, "ry": 4}


@torch.no_grad()
def pose_agreement(objective: StageObjective, batches: list) -> dict[str, float]:
    """Correlation with the ground truth and spread of ``tz`` and ``ry`` of ``T_{first -> second frame}``."""
    objective.model.eval()
    pred, true = [], []
    for clip in batches:
        pred.append(pose_mat_to_vec(objective.rollout(clip).pose_to_anchor(0).float()))
        true.append(pose_mat_to_vec(relative_poses(clip.poses)[:, 0]))
    pred, true = torch.cat(pred), torch.cat(true)
    row = {}
    for name, i in POSE_TERMS.items():
        row[f"{name} corr"] = float(torch.corrcoef(torch.stack([pred[:, i], true[:, i]]))[0, 1])
        row[f"{name} std"] = float(pred[:, i].std())
        row[f"{name} gt std"] = float(true[:, i].std())
    return row


@torch.no_grad()
def depth_scale(objective: StageObjective, batches: list) -> dict[str, float]:
    """The median-scaling factor of the anchors' depth (median over the anchors) and the share of pixels at D_min."""
    model = objective.model
    model.eval()
    meter, at_min, pixels = DepthMetrics(model.min_depth, model.max_depth), 0, 0  # scaled as the evaluation scales
    for clip in batches:
        r = objective.rollout(clip)
        pred = r.frame_depth(r.anchor).depth[FULL_RES].float()
        meter.update(pred, clip.depth[:, r.anchor])
        at_min += int((pred < 1.05 * model.min_depth).sum())
        pixels += pred.numel()
    return {"scale": meter.compute()["scale_median"], "at D_min": at_min / pixels}


def supervised_depth(r: Rollout, match_gain: bool = False) -> torch.Tensor:
    """The SILog loss of the anchor's depth (Lee et al., "From Big to Small", 2019: Eigen et al.'s scale-invariant
    log error with ``lambda = 0.85``, which leaves a little of the scale in), ``sqrt(mean d^2 - 0.85 (mean d)^2)``
    with ``d = log D - log D*`` over the pixels with ground truth in ``(D_min, D_max)``, as monodepth2's evaluation
    keeps them; half of it, as the photometric term is weighted twice. ``match_gain`` is not used."""
    model, a = r.model, r.anchor
    pred, gt = r.frame_depth(a).depth[FULL_RES].float(), r.clip.depth[:, a].float()
    keep = ((gt > model.min_depth) & (gt < model.max_depth)).float()
    d = (pred.log() - gt.clamp(min=model.min_depth).log()) * keep
    n = keep.flatten(1).sum(1).clamp(min=1)
    mean = d.flatten(1).sum(1) / n
    return 0.5 * (d.square().flatten(1).sum(1) / n - 0.85 * mean.square()).clamp(min=0).sqrt().mean()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recipe")
    parser.add_argument("--steps", type=whole_number(1), default=500)
    parser.add_argument("--every", type=whole_number(1), default=250)
    parser.add_argument("--val-batches", type=whole_number(1), default=6, help="validation batches of 8 clips")
    parser.add_argument("--supervised-depth", action="store_true", help="the true depth instead of the view synthesis")
    args = parser.parse_args()
    if args.supervised_depth:
        TERMS["photometric"] = supervised_depth  # read by StageObjective when it is built below
    recipe = load_recipe(args.recipe)
    torch.manual_seed(recipe.seed)
    spec = recipe.stages[0].model_copy(update={"steps": args.steps})  # its schedule spans the probe's steps
    model = build_model(recipe, torch.device("cpu"))
    freezing = freeze(model, spec, "stages.0")
    objective = StageObjective(model, spec)
    train = build_dataset(recipe.data, recipe.data.train_split, spec.frames, recipe.seed, True)
    val = build_dataset(recipe.data, recipe.data.val_split, spec.frames, recipe.seed, False)
    order = torch.Generator().manual_seed(0)
    val_batches = [b for _, b in zip(range(args.val_batches), DataLoader(val, batch_size=8, shuffle=True,
                                                                          generator=order, collate_fn=collate_clips))]
    optimizer = build_optimizer(freezing.parameters, spec.optimizer)
    scheduler = build_scheduler(optimizer, spec)
    loader = DataLoader(train, batch_size=spec.batch_size, shuffle=True, collate_fn=collate_clips, drop_last=True)
    print("| step | s | depth abs-rel | delta<1.25 | mIoU | tz corr | tz std | tz gt std | ry corr | ry std "
          "| ry gt std | scale | at D_min |")
    print("|" + "---:|" * 13)
    step, start = 0, time.perf_counter()
    while step < args.steps:
        if hasattr(train, "set_epoch"):
            train.set_epoch(step)
        for clip in loader:
            set_modes(model, spec)  # validation leaves the model in eval mode
            terms = objective(clip)
            descend(weighted_loss(spec, terms), optimizer, freezing.parameters, spec.grad_clip)
            scheduler.step()
            step += 1
            if step % args.every == 0 or step == args.steps:
                m = validate(objective, val_batches, torch.device("cpu"))
                p = pose_agreement(objective, val_batches)
                scale = depth_scale(objective, val_batches)
                print(f"| {step} | {time.perf_counter() - start:.0f} | {m['depth_abs_rel']:.3f} | "
                      f"{m['depth_delta1']:.3f} | {100 * m.get('miou', float('nan')):.1f} | "
                      + " | ".join(f"{v:.3f}" if "corr" in k else f"{v:.2g}" for k, v in p.items())
                      + f" | {scale['scale']:.3g} | {scale['at D_min']:.3f} |",
                      flush=True)
            if step >= args.steps:
                break


if __name__ == "__main__":
    main()
