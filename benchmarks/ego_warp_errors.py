"""Which of depth and pose misaligns a checkpoint's ego warp, and where its yaw goes wrong.

For held-out frame pairs ``g`` frames apart, the rigid flow of frame ``t - g`` into frame ``t`` (``rigid_flow``, the
flow the forward warp of eq. 1 applies) is computed from the checkpoint's depth and pose, from its depth with the
true pose, and from the true depth with its pose, and scored by its end-point error against the true rigid flow on
static pixels (``filterkit.metrics.motion.FlowEPE``). The checkpoint's depth is median-scaled to the truth per
image, and so is its translation by the same factor wherever it meets the other's truth; its own depth with its own
pose needs no scale. The pose head runs from a zero camera state, as stage 1 and stage 2 see it. Then, per
validation sequence, the true and the predicted yaw (degrees per pair): a sequence whose turn the pose head reads
the wrong way shows here. docs/results.md quotes the tables.

    PYTHONPATH=. python benchmarks/ego_warp_errors.py CHECKPOINT [--gaps 1 2] [--batches 4]
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import torch
from kornia.geometry.conversions import rotation_matrix_to_axis_angle
from torch.utils.data import DataLoader

from filterkit.api import load_model
from filterkit.arguments import whole_number
from filterkit.data.sample import collate_clips
from filterkit.geometry import rigid_flow
from filterkit.metrics.depth import DepthMetrics
from filterkit.metrics.motion import FlowEPE, relative_poses
from filterkit.train.data import build_dataset
from filterkit.train.rollout import FULL_RES


def yaw_degrees(T: torch.Tensor) -> torch.Tensor:
    """The rotation about the camera's y axis (down) of poses ``(B, 4, 4)``, degrees."""
    return torch.rad2deg(rotation_matrix_to_axis_angle(T[:, :3, :3].contiguous())[:, 1])


@torch.no_grad()
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--gaps", type=whole_number(1), nargs="+", default=(1, 2),
                        help="frames between source and target")
    parser.add_argument("--batches", type=whole_number(1), default=4, help="validation batches of 16 pairs per gap")
    args = parser.parse_args()
    model, recipe, _ = load_model(args.checkpoint, device="cpu")
    print("static-pixel EPE (px) of the rigid flow against the true one")
    print("| gap | zero flow | depth and pose | depth, true pose | true depth, pose |\n|---:|---:|---:|---:|---:|")
    for gap in args.gaps:
        data = build_dataset(recipe.data, recipe.data.val_split, [-gap, 0], recipe.seed, False)
        loader = DataLoader(data, batch_size=16, shuffle=True, generator=torch.Generator().manual_seed(0),
                            collate_fn=collate_clips)
        meters = defaultdict(FlowEPE)
        for _, clip in zip(range(args.batches), loader):
            source, target = model.encode(clip.images[:, 0]), model.encode(clip.images[:, 1])
            depth = model.estimate_depth(source.h, source, (FULL_RES,)).depth[FULL_RES]
            T = model.estimate_ego_motion(source, target).T
            T_true = relative_poses(clip.poses)[:, 0]
            depth_true = clip.depth[:, 0].clamp(model.min_depth, model.max_depth)
            scaling = DepthMetrics(model.min_depth, model.max_depth)  # the evaluation's median scaling
            scaling.update(depth, clip.depth[:, 0])
            scale = torch.tensor(scaling.ratios, dtype=depth.dtype).view(-1, 1)
            T_scaled = T.clone()
            T_scaled[:, :3, 3] *= scale
            truth, moving = rigid_flow(depth_true, T_true, clip.K), clip.moving[:, 0]
            meters["zero"].update(torch.zeros_like(truth), truth, moving)
            meters["both"].update(rigid_flow(depth, T, clip.K), truth, moving)
            meters["depth"].update(rigid_flow(depth * scale.view(-1, 1, 1, 1), T_true, clip.K), truth, moving)
            meters["pose"].update(rigid_flow(depth_true, T_scaled, clip.K), truth, moving)
        row = " | ".join(f"{meters[k].compute()['epe_static']:.3f}" for k in ("zero", "both", "depth", "pose"))
        print(f"| {gap} | {row} |")
    data = build_dataset(recipe.data, recipe.data.val_split, [-1, 0], recipe.seed, False)
    yaws = defaultdict(list)
    for batch in DataLoader(data, batch_size=16, collate_fn=collate_clips):
        source, target = model.encode(batch.images[:, 0]), model.encode(batch.images[:, 1])
        pairs = zip(batch.sequence, yaw_degrees(relative_poses(batch.poses)[:, 0]),
                    yaw_degrees(model.estimate_ego_motion(source, target).T))
        for sequence, true, predicted in pairs:
            yaws[sequence].append((float(true), float(predicted)))
    print("\nyaw per frame pair (degrees)")
    print("| sequence | true, mean | true, largest | predicted at the largest | RMSE | RMSE of zero yaw |")
    print("|---|---:|---:|---:|---:|---:|")
    for sequence, pairs in yaws.items():
        true, predicted = torch.tensor(pairs).T
        k = int(true.abs().argmax())
        print(f"| {sequence} | {true.mean():+.2f} | {true[k]:+.2f} | {predicted[k]:+.2f} "
              f"| {(predicted - true).square().mean().sqrt():.2f} | {true.square().mean().sqrt():.2f} |")


if __name__ == "__main__":
    main()
