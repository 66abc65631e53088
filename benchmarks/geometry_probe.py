"""How fast stage 1 of a recipe learns depth and ego-motion: validation numbers every few steps.

Trains the first stage of a recipe (its losses, frames, batch size, optimiser, learning-rate schedule over the
probe's steps and gradient clipping) and prints, every ``--every`` steps, one row: held-out depth abs-rel and
delta<1.25 (median-scaled), mIoU, and for the pose of the first frame pair of each validation clip the correlation
with the ground truth and the standard deviation over the clips of the forward translation ``tz`` and the yaw ``ry``.
A pose head that predicts the same motion for every input shows a yaw deviation far below the ground truth's and a
correlation near zero; depth then stops improving. Nothing is written besides the table; docs/results.md quotes it.

    OMP_NUM_THREADS=1 PYTHONPATH=. python benchmarks/geometry_probe.py RECIPE [--steps N] [--every K]
"""

from __future__ import annotations

import argparse
import time

import torch
from torch.utils.data import DataLoader

from filterkit.data.sample import collate_clips
from filterkit.geometry.pose import pose_mat_to_vec
from filterkit.metrics.motion import relative_poses
from filterkit.recipe import load_recipe
from filterkit.train.data import build_dataset
from filterkit.train.engine import _build_model
from filterkit.train.objectives import StageObjective
from filterkit.train.stages import build_optimizer, build_scheduler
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recipe")
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--every", type=int, default=250)
    parser.add_argument("--val-batches", type=int, default=6, help="validation batches of 8 clips")
    args = parser.parse_args()
    recipe = load_recipe(args.recipe)
    torch.manual_seed(recipe.seed)
    spec = recipe.stages[0].model_copy(update={"steps": args.steps})  # its schedule spans the probe's steps
    model = _build_model(recipe, torch.device("cpu"))
    objective = StageObjective(model, spec)
    train = build_dataset(recipe.data, recipe.data.train_split, spec.frames, recipe.seed, True)
    val = build_dataset(recipe.data, recipe.data.val_split, spec.frames, recipe.seed, False)
    order = torch.Generator().manual_seed(0)
    val_batches = [b for _, b in zip(range(args.val_batches), DataLoader(val, batch_size=8, shuffle=True,
                                                                          generator=order, collate_fn=collate_clips))]
    optimizer = build_optimizer(model.parameters(), spec.optimizer)
    scheduler = build_scheduler(optimizer, spec)
    loader = DataLoader(train, batch_size=spec.batch_size, shuffle=True, collate_fn=collate_clips, drop_last=True)
    weights = {k: w for k, w in spec.losses.items() if w}
    print("| step | s | depth abs-rel | delta<1.25 | mIoU | tz corr | tz std | tz gt std | ry corr | ry std | ry gt std |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    step, start = 0, time.perf_counter()
    while step < args.steps:
        if hasattr(train, "set_epoch"):
            train.set_epoch(step)
        for clip in loader:
            model.train()
            terms = objective(clip)
            loss = sum(weights[k] * v for k, v in terms.items())
            optimizer.zero_grad()
            loss.backward()
            if spec.grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(model.parameters(), spec.grad_clip)
            optimizer.step()
            scheduler.step()
            step += 1
            if step % args.every == 0 or step == args.steps:
                m = validate(objective, val_batches, torch.device("cpu"))
                p = pose_agreement(objective, val_batches)
                print(f"| {step} | {time.perf_counter() - start:.0f} | {m['depth_abs_rel']:.3f} | "
                      f"{m['depth_delta1']:.3f} | {100 * m.get('miou', float('nan')):.1f} | "
                      + " | ".join(f"{v:.3f}" if "corr" in k else f"{v:.2g}" for k, v in p.items()) + " |",
                      flush=True)
            if step >= args.steps:
                break


if __name__ == "__main__":
    main()
