"""Temporal consistency when the filter also carries the segmentation decoder's skip from frame to frame
(inference only; not in the paper, whose filter moves and fuses the scene state alone).

At each step ``t`` after the first, every skip map of the decoder (DeepLabV3+'s stride-4 features) is filtered as
the scene state is: the previous frame's filtered skip ``k_{t-1}`` is forward-warped with the depth of ``s_{t-1}``
(decoded at full resolution, its disparity average-pooled to the skip's grid, as the ``ego`` step's
``depth_stride`` does) and the step's camera motion, then moved by the step's residual flow (upsampled to the skip's
grid), and blended with the current frame's skip by a constant memory ``u`` where the move covers it::

    k_t = u * v * move(k_{t-1}) + (1 - u * v) * skip_t,      y_t = D_seg(s_t, k_t)

with ``v`` the coverage of the warps. The weights are the checkpoint's, trained without it. For each ``--memory U``
the script evaluates the filter so changed beside the per-frame model, as the README's command evaluates them.

    PYTHONPATH=. python benchmarks/skip_memory.py RECIPE STAGE1_CKPT FILTER_CKPT --out DIR [--memory U ...]
"""

from __future__ import annotations

import argparse
import contextlib
import json
from dataclasses import replace
from pathlib import Path

import torch.nn.functional as F
from oracle_geometry import table
from torch import Tensor

from filterkit.eval.run import evaluate
from filterkit.filter.state import FilterState, StepOutputs
from filterkit.filter.structured import StructuredFilter
from filterkit.geometry import backward_warp, forward_warp, scale_intrinsics, upsample_flow
from filterkit.losses import disp_to_depth
from filterkit.recipe import load_recipe


def moved_skip(model: StructuredFilter, skip: Tensor, state: FilterState, out: StepOutputs, K: Tensor
               ) -> tuple[Tensor, Tensor]:
    """A skip map of frame ``t-1`` moved as the step moved ``s_{t-1}``: ego warp, then residual flow."""
    h, w = skip.shape[-2:]
    H, W = out.features.image_size
    disp = model.estimate_depth(state.scene, state.features, (1,)).disp[1]
    depth = disp_to_depth(F.adaptive_avg_pool2d(disp, (h, w)), model.min_depth, model.max_depth)
    moved, valid = forward_warp(skip, depth, out.pose, scale_intrinsics(K, w / W, h / H))
    if out.residual_flow is not None:
        moved, covered = backward_warp(moved, upsample_flow(out.residual_flow, (h, w)))
        valid = valid * covered
    return moved, valid


@contextlib.contextmanager
def skip_memory(u: float):
    """Runs every filter with an ego step with its decoder's skips filtered by memory ``u`` while the block runs."""
    step, memory = StructuredFilter.step, {}

    def filtered(self, frame, K, state, **decode):
        out, new_state = step(self, frame, K, state, **decode)
        if out.pose is None:
            return out, new_state
        first = state.scene is state.features.h  # the state after ``init``: its skips are the frame's own
        previous = state.features.skips if first else memory.pop(id(state))
        skips = []
        for skip, current in zip(previous, out.features.skips):
            moved, valid = moved_skip(self, skip, state, out, K)
            skips.append(u * valid * moved + (1 - u * valid) * current)
        memory[id(new_state)] = tuple(skips)
        out.logits = self.decode_segmentation(out.state, replace(out.features, skips=tuple(skips)))
        return out, new_state

    StructuredFilter.step = filtered
    try:
        yield
    finally:
        StructuredFilter.step = step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recipe", type=Path)
    parser.add_argument("stage1", type=Path, help="the stage-1 checkpoint the per-frame model is evaluated from")
    parser.add_argument("filter", type=Path, help="the trained filter (its final checkpoint)")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--memory", type=float, nargs="+", default=[0.5], metavar="U")
    parser.add_argument("--per-frame-recipe", type=Path, default=Path("recipes/synthetic/per_frame.yaml"))
    args = parser.parse_args()
    if not all(0.0 <= u < 1.0 for u in args.memory):
        parser.error(f"--memory: expected values in [0, 1), got {args.memory}")
    recipe, summary = load_recipe(args.recipe), {}
    for u in args.memory:
        with skip_memory(u):
            results = evaluate(recipe, [args.stage1, args.filter], names=["per-frame", f"skip memory {u}"],
                               out=args.out / f"eval_{u}", recipes=[load_recipe(args.per_frame_recipe), None],
                               progress=False)
        summary.update(table(results["models"]))
    (args.out / "skip_memory.json").write_text(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
