"""How well a flow field on a coarse grid can represent the residual flow at all.

The residual flow decoder predicts its flow on a grid (the state's, or its own) and the filter upsamples it
bilinearly to the image (``filterkit.geometry.resize_flow``), so its end-point error on moving pixels is bounded
below by what the grid can express. Prints the EPE on moving pixels (``filterkit.metrics.motion.FlowEPE``) of zero
flow (the reference of the main table) and of the target itself average-pooled to each stride and upsampled back:
one field that grid can hold, so a decoder at that stride can do at least as well. If the pooled target at the
decoder's stride is far below zero flow, a decoder that stays near zero is limited by what it learned, not by its
grid. docs/results.md quotes the tables.

The target is, without ``--checkpoint``, the true object motion of held-out frame pairs; with it, what the
evaluation scores the checkpoint's residual flow against: the misalignment that the filter's own ego warp leaves,
the filter run online over the whole evaluation sequences as ``filterkit eval`` runs it
(:mod:`filterkit.eval.meters`). With it the table also scores the filter's own residual flow, and a second table
splits the moving pixels by the length of their target: where the decoder removes misalignment and where it adds
some. ``--teacher NAME=ARGS`` (with ``--checkpoint``, repeatable) also scores a flow teacher that needs only the frames
(``opencv_dis``) between the same two frames the teacher of eq. 5 compares, ``x^_t`` (``x_{t-1}`` moved by the
filter's ego warp) and ``x_t``: what a classical flow finds in them. ``--split`` and ``--sequences`` (with
``--checkpoint``) run the filter over other sequences than the evaluation's, e.g. the first 8 of the training split,
so that a teacher's settings are not chosen on the sequences the main table scores.

    PYTHONPATH=. python benchmarks/residual_flow_bound.py [--recipe R | --checkpoint CKPT] [--strides 8 4 2]
        [--batches 8] [--teacher 'opencv_dis={"finest_scale": 0}'] [--split train --sequences 8]
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.utils.data import DataLoader, Subset

from filterkit.api import load_model
from filterkit.data.sample import collate_clips
from filterkit.eval.flows import ground_truth_teachers, sequence_flows
from filterkit.geometry import flow_into_warped, forward_warp, resize_flow, rigid_flow
from filterkit.metrics.motion import FlowEPE
from filterkit.recipe import load_recipe
from filterkit.registry import build
from filterkit.train.data import build_dataset


LENGTHS = (0.0, 0.5, 1.0, 2.0, 4.0, float("inf"))  # px: the bins of the target's length on moving pixels


def object_motion(recipe, batches: int) -> Iterator[tuple[Tensor, Tensor, None, None, None]]:
    """``(target, moving, None, None, None)`` of held-out frame pairs: the true object motion and the moving
    pixels."""
    data = build_dataset(recipe.data, recipe.data.val_split, [-1, 0], recipe.seed, False)
    teacher = build("flow_teachers", "ground_truth", {"kind": "residual_flow"})
    loader = DataLoader(data, batch_size=8, shuffle=True, generator=torch.Generator().manual_seed(0),
                        collate_fn=collate_clips)
    for _, clip in zip(range(batches), loader):
        yield teacher(clip.images[:, 0], clip.images[:, 1], clip=clip, pair=(0, 1)), clip.moving[:, 1], None, None, None


@torch.no_grad()
def ego_misalignment(model, recipe, frames_too: bool, split: str, sequences: int | None) -> Iterator[
        tuple[Tensor, Tensor, Tensor, Tensor | None, tuple[Tensor, Tensor] | None]]:
    """``(target, moving, valid, residual flow, (x^_t, x_t))`` of every step of the filter over the whole sequences
    of ``split`` (the first ``sequences`` of them, or all): the flow from the frame its ego warp moved (``x^_t``:
    ``x_{t-1}`` with the full-resolution depth of ``s_{t-1}``) to ``x_t`` and where it is defined, the filter's
    residual flow upsampled to the frame (None without an object step), and, with ``frames_too``, the two frames
    (else None)."""
    frames = list(range(recipe.data.dataset.args.frames_per_sequence))
    data = build_dataset(recipe.data, split, frames, recipe.seed, augment=False)
    if sequences is not None:
        data = Subset(data, range(min(sequences, len(data))))
    truth = ground_truth_teachers()
    for clip in DataLoader(data, batch_size=1, collate_fn=collate_clips):
        flows = sequence_flows(clip, truth[0], both_directions=False, ground_truth=truth)
        out, state = model.init(clip.images[:, 0], clip.K)
        for t in range(1, clip.images.shape[1]):
            depth = model.estimate_depth(out.state, out.features, strides=(1,)).depth[1]
            out, state = model.step(clip.images[:, t], clip.K, state, decode_propagated=False)
            if out.pose is None:
                raise SystemExit("--checkpoint: its filter has no ego step, so no ego warp leaves a misalignment")
            target, valid = flow_into_warped(flows.gt_flow[t], rigid_flow(depth, out.pose, clip.K))
            residual = None if out.residual_flow is None else resize_flow(out.residual_flow, target.shape[-2:])
            frames = None
            if frames_too:
                frames = forward_warp(clip.images[:, t - 1], depth, out.pose, clip.K)[0], clip.images[:, t]
            yield target, flows.gt_moving[t], valid > 0, residual, frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="recipes/synthetic/mcds_vss.yaml")
    parser.add_argument("--checkpoint", help="score the misalignment this filter's ego warp leaves instead")
    parser.add_argument("--strides", type=int, nargs="+", default=(8, 4, 2))
    parser.add_argument("--batches", type=int, default=8, help="validation batches of 8 frame pairs (without "
                                                              "--checkpoint)")
    parser.add_argument("--teacher", action="append", default=[], metavar="NAME=ARGS",
                        help="with --checkpoint: also score this flow teacher (JSON arguments) from x^_t to x_t")
    parser.add_argument("--split", help="with --checkpoint: the split to run the filter over (default: the "
                                        "evaluation's)")
    parser.add_argument("--sequences", type=int, help="with --checkpoint: only the first N sequences of the split")
    args = parser.parse_args()
    if args.teacher and not args.checkpoint:
        parser.error("--teacher needs --checkpoint: it compares the frames the filter's ego warp moved")
    teachers = {}
    for spec in args.teacher:
        name, _, teacher_args = spec.partition("=")
        try:
            parsed = json.loads(teacher_args or "{}")
        except json.JSONDecodeError as e:
            parser.error(f"--teacher {spec!r}: ARGS is not JSON ({e})")
        teachers[f"{name} {teacher_args or '{}'} from x^_t to x_t"] = build("flow_teachers", name, parsed)
    if args.checkpoint:
        model, recipe, _ = load_model(args.checkpoint, device="cpu")
        split = args.split or recipe.eval.split
        pairs = ego_misalignment(model, recipe, bool(teachers), split, args.sequences)
        what = f"the misalignment that the ego warp of {args.checkpoint} leaves"
    else:
        recipe = load_recipe(args.recipe)
        pairs, split, what = object_motion(recipe, args.batches), recipe.data.val_split, "the true object motion"
    meters = {"zero flow": FlowEPE(), **{f"target pooled to stride {s}": FlowEPE() for s in args.strides},
              **{name: FlowEPE() for name in teachers}}
    by_length = {bounds: (FlowEPE(), FlowEPE()) for bounds in zip(LENGTHS, LENGTHS[1:])}  # zero flow, the filter's
    moving, count = [], 0
    for target, mask, valid, residual, frames in pairs:
        moving.append(mask.float().mean())
        for name, teacher in teachers.items():
            meters[name].update(teacher(*frames), target, mask, valid)
        count += target.shape[0]
        meters["zero flow"].update(torch.zeros_like(target), target, mask, valid)
        if residual is not None:
            meters.setdefault("the filter's residual flow", FlowEPE()).update(residual, target, mask, valid)
            length = target.norm(dim=1, keepdim=True)
            for (low, high), (zero, ours) in by_length.items():
                inside = mask & (length >= low) & (length < high)
                zero.update(torch.zeros_like(target), target, inside, valid)
                ours.update(residual, target, inside, valid)
        for s in args.strides:
            coarse = F.avg_pool2d(target, s) / s  # in pixels of the stride-s grid
            meters[f"target pooled to stride {s}"].update(resize_flow(coarse, target.shape[-2:]), target, mask,
                                                          valid)
    print(f"target: {what}; {count} frame pairs of the {split} split, "
          f"{100 * float(torch.stack(moving).mean()):.1f}% of their pixels moving")
    print("| flow | EPE on moving pixels (px) | on static pixels |\n|---|---:|---:|")
    for name, meter in meters.items():
        scores = meter.compute()
        print(f"| {name} | {scores['epe_moving']:.3f} | {scores['epe_static']:.3f} |")
    total = sum(zero.counts["moving"] for zero, _ in by_length.values())
    if total:
        print("\n| target length on moving pixels (px) | share | zero flow | the filter's residual flow |\n"
              "|---|---:|---:|---:|")
        for (low, high), (zero, ours) in by_length.items():
            if zero.counts["moving"]:
                print(f"| {low:g}-{high:g} | {zero.counts['moving'] / total:.3f} | {zero.compute()['epe_moving']:.3f} "
                      f"| {ours.compute()['epe_moving']:.3f} |")


if __name__ == "__main__":
    main()
