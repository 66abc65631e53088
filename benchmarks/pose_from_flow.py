"""What the frames and the model's depth hold of the camera motion: the pose ``T_{t-1 -> t}`` that moves the depth of
frame ``t - 1`` along a classical optical flow, scored beside the trained filter's poses.

For each pair of frames of the evaluation's sequences, OpenCV's DIS flow (``opencv_dis``, with the synthetic
recipe's settings) from ``x_{t-1}`` to ``x_t`` gives where each pixel ``p`` of ``t - 1`` went. With a depth ``D`` of
``t - 1``, the pose minimises the reprojection error ``|pi(K (R D K^-1 p + t)) - (p + f(p))|`` over every fourth
pixel by Gauss-Newton with Huber weights (1 px), from the identity (``solve_pose``). The depths compared:

* the true depth, its static pixels only (the true moving mask): what DIS's flow holds;
* the true depth, every pixel (the Huber weights alone keep the moving objects out);
* the per-frame depth of the checkpoint's model (what stage 1 learned), every pixel;
* the same depth rescaled per frame to a constant camera height: the height above the plane fitted to the pixels
  the model segments as road (the translation's length is then in units of the camera height, which does not
  change, where the model's depth changes its scale from frame to frame).

The errors are those of ``filterkit eval`` (one translation scale per 30-frame sequence, ``pose_errors``), with
``translation_error_parts``' split into direction and speed. docs/results.md quotes the table.

    PYTHONPATH=. python benchmarks/pose_from_flow.py CHECKPOINT [--sequences N]
"""

from __future__ import annotations

import argparse

import torch
from torch.utils.data import DataLoader, Subset

from benchmarks.pose_errors import predicted_poses, row
from filterkit.api import load_model
from filterkit.arguments import whole_number
from filterkit.data.labels import CLASS_NAMES
from filterkit.data.sample import collate_clips
from filterkit.geometry import backproject, pixel_grid, pose_vec_to_mat, project
from filterkit.metrics import relative_poses, trivial_poses
from filterkit.registry import build
from filterkit.train.data import build_dataset
from filterkit.train.rollout import FULL_RES

DIS = {"finest_scale": 0, "patch_size": 12, "patch_stride": 4}  # the synthetic recipe's initial flow
ROAD = CLASS_NAMES.index("road")
HUBER_PX = 1.0


def moved_pixels(vec: torch.Tensor, points: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Pixels ``(N, 2)`` of the points ``(N, 3)`` of camera ``t - 1`` moved by the pose ``vec`` ``(6,)``."""
    T = pose_vec_to_mat(vec[None])[0]
    moved = points @ T[:3, :3].T + T[:3, 3]
    return project(moved.T.reshape(1, 3, -1, 1), K[None])[0][0, :, :, 0].T


def lifted(depth: torch.Tensor, K: torch.Tensor, where: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The pixels ``(N, 2)`` of ``depth`` ``(H, W)`` where ``where`` and their 3D points ``(N, 3)``, in float64."""
    H, W = depth.shape
    pixels = pixel_grid(H, W, depth.double())[:2].view(2, H, W)[:, where].T
    points = backproject(depth.double()[None, None], K.double()[None])[0][:, where].T
    return pixels, points


def solve_pose(depth: torch.Tensor, flow: torch.Tensor, K: torch.Tensor, use: torch.Tensor,
               iterations: int = 15, step: int = 4) -> torch.Tensor:
    """``(4, 4)`` ``T_{t-1 -> t}`` that moves the points of ``depth`` ``(H, W)`` along ``flow`` ``(2, H, W)``.

    Gauss-Newton on the reprojection error of every ``step``-th pixel in each direction where ``use`` ``(H, W)``,
    with Huber weights; the border of 4 pixels is left out (DIS extrapolates there)."""
    keep = torch.zeros_like(use)
    keep[4:-4:step, 4:-4:step] = True
    keep &= use
    p, points = lifted(depth, K, keep)
    target = p + flow[:, keep].T.double()
    K = K.double()
    vec = torch.zeros(6, dtype=torch.float64)

    def residual(x: torch.Tensor) -> torch.Tensor:
        return (moved_pixels(x, points, K) - target).flatten()

    for _ in range(iterations):
        r = residual(vec)
        J = torch.func.jacfwd(residual)(vec)
        norm = r.view(-1, 2).norm(dim=1)
        w = (HUBER_PX / norm.clamp(min=HUBER_PX)).repeat_interleave(2)
        JtW = J.T * w
        vec = vec - torch.linalg.solve(JtW @ J + 1e-9 * torch.eye(6, dtype=vec.dtype), JtW @ r)
    return pose_vec_to_mat(vec[None])[0]


def camera_height(depth: torch.Tensor, K: torch.Tensor, road: torch.Tensor) -> torch.Tensor:
    """Distance from the camera to the plane fitted (least squares, by SVD) to the points of ``depth`` where
    ``road``."""
    points = lifted(depth, K, road)[1]
    centre = points.mean(0)
    normal = torch.linalg.svd(points - centre, full_matrices=False).Vh[-1]
    return (centre @ normal).abs()


@torch.no_grad()
def flow_poses(model: torch.nn.Module, dataset, sequences: int) -> dict[str, torch.Tensor]:
    """The poses of each variant (module docstring) and the truth, each ``(clips, pairs, 4, 4)``."""
    teacher = build("flow_teachers", "opencv_dis", DIS)
    names = ("true depth, static pixels", "true depth, all pixels", "model depth", "model depth, camera height")
    poses: dict[str, list[torch.Tensor]] = {name: [] for name in (*names, "truth")}
    for index, clip in enumerate(DataLoader(dataset, batch_size=1, collate_fn=collate_clips)):
        if index == sequences:
            break
        images, K = clip.images[0], clip.K[0]
        features = [model.encode(images[t:t + 1]) for t in range(len(images))]
        depth = [model.estimate_depth(f.h, f, (FULL_RES,)).depth[FULL_RES][0, 0] for f in features]
        road = [model.decode_segmentation(f.h, f).argmax(1)[0] == ROAD for f in features]
        height = [camera_height(d, K, r) for d, r in zip(depth, road)]
        flows = teacher(images[1:], images[:-1])  # at the pixels of t - 1, pointing into t
        rows: dict[str, list[torch.Tensor]] = {name: [] for name in names}
        for t in range(1, len(images)):
            true_depth, flow = clip.depth[0, t - 1, 0], flows[t - 1]
            everywhere = torch.ones_like(true_depth, dtype=torch.bool)
            rows[names[0]].append(solve_pose(true_depth, flow, K, ~clip.moving[0, t - 1, 0]))
            rows[names[1]].append(solve_pose(true_depth, flow, K, everywhere))
            ours = solve_pose(depth[t - 1], flow, K, everywhere)
            rows[names[2]].append(ours)
            scaled = ours.clone()
            scaled[:3, 3] /= height[t - 1]
            rows[names[3]].append(scaled)
        for name in names:
            poses[name].append(torch.stack(rows[name])[None])
        poses["truth"].append(relative_poses(clip.poses).double())
    return {name: torch.cat(p) for name, p in poses.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--sequences", type=whole_number(1), default=8, help="evaluation sequences to score (8: all)")
    args = parser.parse_args()
    model, recipe, _ = load_model(args.checkpoint, device="cpu")
    frames = list(recipe.eval.frames)
    dataset = build_dataset(recipe.data, recipe.eval.split, frames, recipe.seed, augment=False)
    poses = flow_poses(model, dataset, args.sequences)
    gt = poses.pop("truth")
    count = len(gt)
    recurrent, stateless, _ = predicted_poses(model, Subset(dataset, range(count)))  # the sequences scored
    print(f"{count} sequences of {len(frames)} frames\n")
    print("| poses | t-err (m) | r-err (deg) | t-err, direction only | t-err, speed only | speed corr | speed spread |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, pred in poses.items():
        print(row(f"DIS flow + {name}", pred, gt))
    print(row("the filter (recurrent camera state)", recurrent.double(), gt))
    print(row("its pose head from a zero camera state", stateless.double(), gt))
    print(row("identity rotation, constant forward motion", trivial_poses(gt), gt))


if __name__ == "__main__":
    main()
