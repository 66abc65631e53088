"""Where the ego-motion error of a trained filter comes from: its translation error split into direction and speed
(``filterkit.metrics.translation_error_parts``), for the filter's poses with its recurrent camera state and for its
pose head run from a zero camera state on each frame pair, beside the trivial reference.

Runs the checkpoint's filter online over the clips of ``--frames`` consecutive frames of the evaluation split of its
own recipe (30: the whole synthetic sequences, as ``filterkit eval`` does; fewer: every window of that length) and
prints three tables: the errors; the errors by place in the clip, with the sideways share of each predicted
translation (``|t_x| / |t|``, zero for a car) beside the true yaw; and the speed of the pose head on frame pairs
``g = 1 ... 4`` apart against the true speed and against the scale of the depth of the pair's later frame (the
spread over a clip of ``log(|t_pred| / |t_gt|)``, of the median-scaling factor of that depth, and their
correlation: if the pose followed the depth's scale, each clip's speed error would be the depth's); and, for each
rotation angle (pitch ``rx``, yaw ``ry``, roll ``rz`` about the camera's axes), the gain and offset of the line
through the predicted against the true angles, their correlation, and the correlation of the yaw's error with the
sideways share of the translation (a turn read partly as sideways motion: negative). docs/results.md quotes them.

    PYTHONPATH=. python benchmarks/pose_errors.py CHECKPOINT [--frames N]
"""

from __future__ import annotations

import argparse

import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader

from filterkit.api import load_model
from filterkit.data.sample import collate_clips
from filterkit.geometry import compose, invert_pose, pose_mat_to_vec
from filterkit.metrics import pose_errors, relative_poses, translation_error_parts, trivial_poses
from filterkit.metrics.depth import DepthMetrics
from filterkit.train.data import build_dataset
from filterkit.train.rollout import FULL_RES

GAPS = (1, 2, 3, 4)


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


def correlation(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pearson correlation along the last dimension."""
    a, b = a - a.mean(-1, keepdim=True), b - b.mean(-1, keepdim=True)
    return (a * b).sum(-1) / (a.square().sum(-1) * b.square().sum(-1)).sqrt().clamp(min=1e-24)


@torch.no_grad()
def speed_against_depth_scale(model: torch.nn.Module, dataset, gap: int) -> dict[str, float]:
    """The pose head on the pairs ``(t - gap, t)`` of each clip: spread of ``log(|t_pred| / |t_gt|)``, its correlation
    with the true speed, the spread of ``log`` of frame ``t``'s median-scaling factor, and the correlation of the
    two logs (a pose that follows the depth's scale: -1). Means over clips."""
    measures = []
    for clip in DataLoader(dataset, batch_size=1, collate_fn=collate_clips):
        images, poses, depth = clip.images[0], clip.poses[0], clip.depth[0]
        later = torch.arange(gap, len(images))
        earlier, features = model.encode(images[later - gap]), model.encode(images[later])
        t_pred = model.estimate_ego_motion(earlier, features).T[:, :3, 3].norm(dim=-1)
        t_gt = compose(poses[later - gap], invert_pose(poses[later]))[:, :3, 3].norm(dim=-1)
        pred = model.estimate_depth(features.h, features, (FULL_RES,)).depth[FULL_RES]
        scaling = DepthMetrics(model.min_depth, model.max_depth)  # the evaluation's median scaling
        scaling.update(pred, F.interpolate(depth[later], size=pred.shape[-2:], mode="nearest"))
        log_speed, log_scale = (t_pred / t_gt).log(), torch.tensor(scaling.ratios, dtype=pred.dtype).log()
        measures.append([log_speed.std(), correlation(t_pred, t_gt), log_scale.std(),
                         correlation(log_speed, log_scale)])
    return dict(zip(("speed spread", "speed corr", "depth scale spread", "corr with depth scale"),
                    torch.tensor(measures).mean(0).tolist()))


def by_place(poses: dict[str, torch.Tensor], gt: torch.Tensor, parts: int = 4) -> None:
    """Prints the t-err and the sideways share of each set of poses over ``parts`` stretches of the clips."""
    errors = {name: pose_errors(p, gt)[0] for name, p in poses.items()}
    sideways = {name: (p[..., 0, 3].abs() / p[..., :3, 3].norm(dim=-1).clamp(min=1e-12)) for name, p in poses.items()}
    yaw = torch.rad2deg(torch.atan2(gt[..., 0, 2], gt[..., 2, 2])).abs()
    print("| pairs | " + " | ".join(f"t-err, {n}" for n in poses) + " | " +
          " | ".join(f"sideways share, {n}" for n in poses) + " | true yaw (deg) |")
    print("|---|" + "---:|" * (2 * len(poses) + 1))
    for chunk in torch.arange(gt.shape[1]).tensor_split(parts):
        first, last = int(chunk[0]) + 1, int(chunk[-1]) + 1
        cells = [errors[n][:, chunk].mean() for n in poses] + [sideways[n][:, chunk].mean() for n in poses]
        print(f"| {first}-{last} | " + " | ".join(f"{float(v):.4f}" for v in cells) +
              f" | {float(yaw[:, chunk].mean()):.3f} |")


def angle_fits(pred: torch.Tensor, gt: torch.Tensor) -> dict[str, list[float]]:
    """Per angle ``rx, ry, rz`` (degrees): gain and offset of the least-squares line ``pred ~ gain * gt + offset``
    over all pairs, and the correlation; then the correlation of the yaw error with the sideways share
    ``t_x / |t|``."""
    vec_pred, vec_gt = (pose_mat_to_vec(p.reshape(-1, 4, 4)) for p in (pred, gt))
    fits = {}
    for i, name in zip((3, 4, 5), ("pitch rx", "yaw ry", "roll rz")):
        a, b = torch.rad2deg(vec_pred[:, i]), torch.rad2deg(vec_gt[:, i])
        gain, offset = torch.linalg.lstsq(torch.stack((b, torch.ones_like(b)), 1), a[:, None]).solution.flatten()
        fits[name] = [float(gain), float(offset), float(correlation(a, b))]
    sideways = vec_pred[:, 0] / vec_pred[:, :3].norm(dim=-1).clamp(min=1e-12)
    fits["yaw error against sideways share"] = [float(correlation(vec_pred[:, 4] - vec_gt[:, 4], sideways))]
    return fits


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
    print("\nBy place in the clip (pair 1 is frames 0 -> 1):\n")
    by_place({"filter": recurrent, "zero state": stateless}, gt)
    print("\nThe rotation against the truth, degrees (gain, offset and correlation of the line through the pairs), "
          "and the correlation of the yaw error with the sideways share:\n")
    print("| poses | pitch rx | yaw ry | roll rz | yaw error / sideways share |\n|---|---|---|---|---:|")
    for name, poses in (("filter", recurrent), ("zero state", stateless)):
        fits = angle_fits(poses, gt)
        cells = [" / ".join(f"{v:.3f}" for v in fits[n]) for n in fits]
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("\nThe pose head from a zero camera state on pairs g frames apart, against the true speed and the depth of "
          "the later frame:\n")
    names = ("speed spread", "speed corr", "depth scale spread", "corr with depth scale")
    print("| g | " + " | ".join(names) + " |\n|---:|" + "---:|" * len(names))
    for gap in GAPS:
        measures = speed_against_depth_scale(model, dataset, gap)
        print(f"| {gap} | " + " | ".join(f"{measures[n]:.4f}" for n in names) + " |")


if __name__ == "__main__":
    main()
