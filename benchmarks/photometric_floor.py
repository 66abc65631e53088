"""How much the stage-1 photometric loss can tell good depth from the scene layout, with and without camera nuisance.

For a batch of training triplets of the synthetic scenes, prints the view-synthesis loss of the geometry stage
(forward warp of both neighbours into the middle frame, per-pixel minimum with auto-masking) for ground-truth pose
with: ground-truth depth, the batch's per-pixel median depth (a layout prior), a constant depth, and no motion at
all, once for each nuisance setting; then ground-truth depth with the true translation scaled. The gap between the
first two columns is all the signal that teaches a model depth beyond the layout, and the gap between the first and
the last ones all that teaches it the camera's speed. ``--offset G`` takes the neighbours ``G`` frames away (the
recipe's stage 1 uses 2);
``--match-gain`` scales each source, warped or not, per colour channel to the mean of the middle frame (over the
pixels the warp covers) before the loss, which undoes the exposure and white-balance flicker between frames.
docs/results.md quotes the table.

    PYTHONPATH=. python benchmarks/photometric_floor.py [--size 64 128] [--batch 16] [--offset 1] [--match-gain]
"""

from __future__ import annotations

import argparse

import torch
from torch.utils.data import DataLoader

from filterkit.data.sample import collate_clips
from filterkit.data.synthetic import Nuisance, SplitSizes, SyntheticArgs, SyntheticDataset
from filterkit.geometry import forward_warp
from filterkit.geometry.pose import compose, invert_pose
from filterkit.losses import matched_gain, min_reprojection_loss

OFF = {"exposure": 0.0, "white_balance": 0.0, "noise": 0.0, "blur_probability": 0.0, "glitch_probability": 0.0}
#: Scales of the true translation: how much the loss tells the camera's speed (at the true depth).
SPEEDS = (0.8, 0.9, 1.1, 1.2)
SETTINGS = {
    "default nuisance": {},
    "none": OFF,
    "noise only": {**OFF, "noise": Nuisance().noise},
    "exposure and white balance only": {**OFF, "exposure": Nuisance().exposure,
                                        "white_balance": Nuisance().white_balance},
    "glitches only": {**OFF, "glitch_probability": Nuisance().glitch_probability},
}


def loss(clip, depths, moving: bool = True, match_gain: bool = False, speed: float = 1.0) -> float:
    """The stage-1 photometric loss of the middle frame with the given per-frame depths and ground-truth pose (its
    translation scaled by ``speed``)."""
    warped, valid, sources, target = [], [], [], clip.images[:, 1]
    for s in (0, 2):
        T = compose(clip.poses[:, s], invert_pose(clip.poses[:, 1])).clone()
        T[:, :3, 3] *= speed
        if not moving:
            T = torch.eye(4).expand_as(T)
        w, v = forward_warp(clip.images[:, s], depths[s], T, clip.K)
        source = clip.images[:, s]
        if match_gain:
            w, source = matched_gain(w, target, v), matched_gain(source, target, torch.ones_like(v))
        warped.append(w)
        valid.append(v)
        sources.append(source)
    return float(min_reprojection_loss(warped, valid, sources, target))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, nargs=2, default=(64, 128))
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--sequences", type=int, default=8, help="training sequences to render")
    parser.add_argument("--offset", type=int, default=1, help="frames between the middle frame and each source")
    parser.add_argument("--match-gain", action="store_true", help="match each source's colour gains to the target")
    args = parser.parse_args()
    print("| nuisance | ground-truth depth | layout (batch median) | constant | no motion | "
          + " | ".join(f"ground-truth depth, speed x{v}" for v in SPEEDS) + " |")
    print("|---|---:|---:|---:|---:|" + "---:|" * len(SPEEDS))
    for name, nuisance in SETTINGS.items():
        torch.manual_seed(0)
        data = SyntheticDataset(SyntheticArgs(size=tuple(args.size), sequences=SplitSizes(train=args.sequences),
                                              nuisance=Nuisance(**nuisance)), split="train",
                                offsets=[-args.offset, 0, args.offset])
        clip = next(iter(DataLoader(data, batch_size=args.batch, shuffle=True, collate_fn=collate_clips)))
        gt = [clip.depth[:, i] for i in range(3)]
        layout = [d.median(0, keepdim=True).values.expand_as(d) for d in gt]
        constant = [torch.full_like(d, float(d.median())) for d in gt]
        row = [loss(clip, depths, match_gain=args.match_gain) for depths in (gt, layout, constant)]
        row.append(loss(clip, gt, moving=False, match_gain=args.match_gain))
        row += [loss(clip, gt, match_gain=args.match_gain, speed=v) for v in SPEEDS]
        print(f"| {name} | " + " | ".join(f"{v:.4f}" for v in row) + " |", flush=True)


if __name__ == "__main__":
    main()
