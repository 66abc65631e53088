"""Where the ego-motion error of a trained filter comes from: its translation error split into direction and speed
(``filterkit.metrics.translation_error_parts``), for the filter's poses with its recurrent camera state and for its
pose head run from a zero camera state on each frame pair, beside the trivial reference.

Runs the checkpoint's filter online over the clips of ``--frames`` consecutive frames of the evaluation split of its
own recipe (30: the whole synthetic sequences, as ``filterkit eval`` does; fewer: every window of that length) and
prints one table. docs/results.md quotes it.

    PYTHONPATH=. python benchmarks/pose_errors.py CHECKPOINT [--frames N]
"""

from __future__ import annotations

import argparse

import torch
from torch.utils.data import DataLoader

from filterkit.api import load_model
from filterkit.data.sample import collate_clips
from filterkit.metrics import pose_errors, relative_poses, translation_error_parts, trivial_poses
from filterkit.train.data import build_dataset


@torch.no_grad()
def predicted_poses(model: torch.nn.Module, dataset) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(filter, zero camera state, ground truth)`` poses ``T_{t-1 -> t}``, each ``(clips, pairs, 4, 4)``."""
    recurrent, stateless, truth = [], [], []
    for clip in DataLoader(dataset, batch_size=1, collate_fn=collate_clips):
        out, state = model.init(clip.images[:, 0], clip.K)
        previous, poses, poses0 = out.features, [], []
        for t in range(1, clip.images.shape[1]):
            out, state = model.step(clip.images[:, t], clip.K, state, decode_propagated=False)
            if out.pose is None:
                raise ValueError("the filter's step gives no pose (StepOutputs.pose): its predict has no ego step")
            poses.append(out.pose)
            poses0.append(model.estimate_ego_motion(previous, out.features).T)
            previous = out.features
        recurrent.append(torch.stack(poses, 1))
        stateless.append(torch.stack(poses0, 1))
        truth.append(relative_poses(clip.poses))
    return torch.cat(recurrent), torch.cat(stateless), torch.cat(truth)


def row(name: str, pred: torch.Tensor, gt: torch.Tensor) -> str:
    t_err, r_err = pose_errors(pred, gt)
    parts = translation_error_parts(pred, gt)
    values = [t_err.mean(), r_err.mean(), parts["direction"].mean(), parts["speed"].mean(),
              parts["speed_corr"].mean(), parts["speed_spread"].mean()]
    return f"| {name} | " + " | ".join(f"{float(v):.4f}" for v in values) + " |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--frames", type=int, default=30, help="frames of one clip (at least 3)")
    args = parser.parse_args()
    if args.frames < 3:
        parser.error(f"--frames: expected at least 3 frames (2 pairs to compare speeds), got {args.frames}")
    model, recipe, _ = load_model(args.checkpoint, device="cpu")
    if model.pose_head is None:
        parser.error(f"{args.checkpoint}: its filter has no pose head")
    dataset = build_dataset(recipe.data, recipe.eval.split, list(range(args.frames)), recipe.seed, augment=False)
    recurrent, stateless, gt = (p.double() for p in predicted_poses(model, dataset))
    print(f"{len(gt)} clips of {args.frames} frames, true speed spread (std / mean over a clip) "
          f"{float(translation_error_parts(gt, gt)['speed_spread'].mean()):.4f}, mean translation "
          f"{float(gt[..., :3, 3].norm(dim=-1).mean()):.3f} m per frame\n")
    print("| poses | t-err (m) | r-err (deg) | t-err, direction only | t-err, speed only | speed corr | speed spread |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    print(row("the filter (recurrent camera state)", recurrent, gt))
    print(row("its pose head from a zero camera state", stateless, gt))
    print(row("identity rotation, constant forward motion", trivial_poses(gt), gt))


if __name__ == "__main__":
    main()
