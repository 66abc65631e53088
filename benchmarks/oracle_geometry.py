"""How much temporal consistency the filter gains with perfect geometry: stage 4 trained and evaluated with the
true depth, camera motion and object motion in place of the learned ones.

The filter's predict steps are replaced, for this script only, by steps that read the ground truth of the clip
being run: the ego step forward-warps ``s_{t-1}`` with the true depth of frame ``t-1`` (inverse depth averaged
over each state cell) and the true ``T_{t-1 -> t}``, and the object step backward-warps the result with the true
object motion (the ``ground_truth`` teacher of kind ``residual_flow``, resized to the state grid), which is the
flow into the exactly ego-warped frame. The checkpoint's stage 4 (``--stage``) is trained on top of a stage-3
checkpoint with the recipe's settings (a stage already finished in ``DIR`` is not trained again), then evaluated
beside the per-frame model, as the README's command does.

``--fixed-gates U ...`` evaluates the trained filter once more for each ``U`` with its update gate replaced by the
constant ``u = U`` (``s_t = U s_full + (1 - U) h_t``, and ``h_t`` in the holes of the moved state): how consistent
the output becomes when it is made of the perfectly moved past.

The true steps also move the decoder's skips for a recipe with ``model.skip_memory``; the tables of
docs/results.md were measured with recipes without it.

``--moved-skips`` also decodes the propagated state for ``L_TC`` with the *previous* frame's skip features, moved
by the true flow, instead of the current frame's: the propagated segmentation is then a prediction from the past
alone (with the current skips, ``L_TC`` can be met by a decoder that leans on them).

    PYTHONPATH=. python benchmarks/oracle_geometry.py RECIPE STAGE3_CKPT STAGE1_CKPT --out DIR [--moved-skips]
        [--fixed-gates U ...]
"""

from __future__ import annotations

import argparse
import contextlib
import json
from dataclasses import replace
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor

from tc_by_class import percent

import filterkit.api
import filterkit.eval.meters
import filterkit.eval.run
import filterkit.train.engine
import filterkit.train.rollout
from filterkit.data.sample import Clip
from filterkit.eval.flows import ground_truth_teachers
from filterkit.eval.report import shared_class_tc, shared_classes
from filterkit.eval.run import evaluate
from filterkit.filter.build import build_filter
from filterkit.filter.fuse import Fusion, FusionResult
from filterkit.filter.predict import Prediction, PredictResult, PredictStep
from filterkit.filter.structured import StructuredFilter, running_statistics_kept
from filterkit.geometry import backward_warp, forward_warp, resize_flow, scale_intrinsics
from filterkit.metrics import relative_poses
from filterkit.recipe import load_recipe
from filterkit.train.engine import train


class Truth:
    """The clip being run, and its exact flows between a frame and the one before it."""

    clip: Clip | None = None
    flow, object_motion = ground_truth_teachers()

    @classmethod
    def frame(cls, image: Tensor) -> int:
        """The index in the clip of the frame ``image`` (the current frame of a filter step)."""
        for t in range(cls.clip.images.shape[1]):
            if torch.equal(cls.clip.images[:, t], image):
                return t
        raise RuntimeError("the filter runs a frame that is not in the clip of the ground truth")

    @classmethod
    def backward(cls, teacher: torch.nn.Module, t: int, size: torch.Size) -> Tensor:
        """The teacher's flow at frame ``t``'s pixels into frame ``t-1``, resized to ``size``."""
        flow = teacher(cls.clip.images[:, t - 1], cls.clip.images[:, t], clip=cls.clip, pair=(t - 1, t))
        return resize_flow(flow, tuple(size))


class TrueEgo(PredictStep):
    """``s_ego = F_fwd(s_{t-1}, D_true, T_true, K)``."""

    def forward(self, model: StructuredFilter, p: Prediction) -> PredictResult:
        t, clip = Truth.frame(p.features.image), Truth.clip
        inverse = 1.0 / clip.depth[:, t - 1].clamp(model.min_depth, model.max_depth)
        T = relative_poses(clip.poses[:, t - 1:t + 1])[:, 0]

        def move(x: Tensor) -> tuple[Tensor, Tensor]:
            """``F_fwd(x, D_true, T_true, K)`` on ``x``'s grid (inverse depth averaged over its cells)."""
            h, w = x.shape[-2:]
            K = scale_intrinsics(p.K, w / p.scene.shape[-1], h / p.scene.shape[-2])
            return forward_warp(x, 1.0 / F.adaptive_avg_pool2d(inverse, (h, w)), T, K, fill_cracks=True)

        s_ego, valid = move(p.scene)
        D = 1.0 / F.adaptive_avg_pool2d(inverse, p.scene.shape[-2:])
        return PredictResult(s_ego, None, {"depth": D, "pose": T, "ego_warped": s_ego, "ego_valid": valid}, move)


class TrueObject(PredictStep):
    """``s_full = warp(s_ego, R_true)``."""

    def forward(self, model: StructuredFilter, p: Prediction) -> PredictResult:
        t = Truth.frame(p.features.image)
        flow = Truth.backward(Truth.object_motion, t, p.scene.shape[-2:])
        s_full, valid = backward_warp(p.scene, flow)
        return PredictResult(s_full, None, {"residual_flow": flow, "object_warped": s_full, "object_valid": valid},
                             lambda x: backward_warp(x, Truth.backward(Truth.object_motion, t, x.shape[-2:])))


def oracle_filter(spec, **kwargs) -> StructuredFilter:
    """The recipe's filter, its ego and object steps replaced by the true ones (other filters as they are)."""
    model = build_filter(spec, **kwargs)
    if [type(s).__name__ for s in model.predict_steps] == ["EgoCompensation", "ObjectCompensation"]:
        model.predict_steps = torch.nn.ModuleList([TrueEgo(), TrueObject()])
    return model


class FixedGate(Fusion):
    """``s_t = u * s_full + (1 - u) * h_t`` with a constant ``u`` where the moved state has a value, ``s_t = h_t`` in
    its holes (where the forward warp left it exactly zero)."""

    def __init__(self, u: float):
        super().__init__()
        self.u = u

    def forward(self, predicted: Tensor, observed: Tensor) -> FusionResult:
        covered = (predicted != 0).any(1, keepdim=True).to(predicted.dtype)
        gate = (self.u * covered).expand_as(predicted)
        return FusionResult(gate * predicted + (1 - gate) * observed, {"update_gate": gate})


def build_oracle_model(recipe, device: torch.device) -> StructuredFilter:
    """``filterkit.train.engine.build_model`` with :func:`oracle_filter`."""
    torch.manual_seed(recipe.seed)
    return oracle_filter(recipe.model).to(device)


def step_with_moved_skips(step):
    """``StructuredFilter.step`` that decodes the propagated state with the previous frame's skips moved by the
    true flow (``propagated_valid`` as ``step`` sets it)."""

    def moved(self, frame, K, state, **kwargs):
        out, new_state = step(self, frame, K, state, **kwargs)
        if out.logits_propagated is not None and out.object_warped is not None:
            t = Truth.frame(out.features.image)
            skips = tuple(backward_warp(s, Truth.backward(Truth.flow, t, s.shape[-2:]))[0]
                          for s in state.features.skips)
            with running_statistics_kept(self.segmentation_decoder):
                out.logits_propagated = self.decode_segmentation(out.object_warped,
                                                                 replace(out.features, skips=skips))
        return out, new_state

    return moved


def remembering_clip(method):
    """Wraps a method whose second argument is the clip the filter is run on."""

    def wrapped(self, model, clip, *args, **kwargs):
        Truth.clip = clip
        return method(self, model, clip, *args, **kwargs)

    return wrapped


def loading_with_gate(u: float):
    """``filterkit.api.load_model`` whose filters (those with predict steps) fuse with :class:`FixedGate` ``u``."""
    load = filterkit.eval.run.load_model

    def loaded(*args, **kwargs):
        model, recipe, payload = load(*args, **kwargs)
        if len(model.predict_steps):
            model.feature_fusion = FixedGate(u)
        return model, recipe, payload

    return loaded


@contextlib.contextmanager
def true_geometry(moved_skips: bool, gate: float | None = None):
    """Builds every filter of training and evaluation with the true predict steps while the block runs (and
    evaluates them with the constant update gate ``gate``)."""
    rollout, meters = filterkit.train.rollout.Rollout, filterkit.eval.meters.ModelMeters
    patches = [(filterkit.api, "build_filter", oracle_filter),
               (filterkit.train.engine, "build_model", build_oracle_model),
               (rollout, "__init__", remembering_clip(rollout.__init__)),
               (meters, "run_sequence", remembering_clip(meters.run_sequence))]
    if moved_skips:
        patches.append((StructuredFilter, "step", step_with_moved_skips(StructuredFilter.step)))
    if gate is not None:
        patches.append((filterkit.eval.run, "load_model", loading_with_gate(gate)))
    saved = [(owner, name, getattr(owner, name)) for owner, name, _ in patches]
    try:
        for owner, name, value in patches:
            setattr(owner, name, value)
        yield
    finally:
        for owner, name, value in saved:
            setattr(owner, name, value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recipe", type=Path)
    parser.add_argument("stage3", type=Path, help="the checkpoint stage 4 starts from")
    parser.add_argument("stage1", type=Path, help="the stage-1 checkpoint the per-frame model is evaluated from")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--stage", default="temporal")
    parser.add_argument("--per-frame-recipe", type=Path, default=Path("recipes/synthetic/per_frame.yaml"))
    parser.add_argument("--moved-skips", action="store_true", help="L_TC decodes with the previous frame's skips")
    parser.add_argument("--fixed-gates", type=float, nargs="*", default=[], metavar="U",
                        help="also evaluate with the update gate fixed at U")
    args = parser.parse_args()
    recipe = load_recipe(args.recipe)
    with true_geometry(args.moved_skips):
        final = train(recipe, args.recipe, stage=args.stage, output=args.out, init=args.stage3,
                      resume=True)["final_checkpoint"]
    summary = {}
    for gate, folder in [(None, "eval"), *((u, f"eval_gate_{u}") for u in args.fixed_gates)]:
        with true_geometry(args.moved_skips, gate):
            name = "true geometry" if gate is None else f"true geometry, u = {gate}"
            results = evaluate(recipe, [args.stage1, Path(final)], names=["per-frame", name], out=args.out / folder,
                               recipes=[load_recipe(args.per_frame_recipe), None], progress=False)
        summary.update(table(results["models"]))
    (args.out / "oracle.json").write_text(json.dumps({"moved_skips": args.moved_skips, "models": summary}, indent=2))


def table(models: dict) -> dict:
    """Prints the segmentation and TC of an evaluation's models; returns them by name."""
    shared, segmented = shared_class_tc(models), shared_class_tc(models, 0.05)
    count = len(shared_classes(models, 0.05))
    print(f"\n| model | mIoU | TC | shared-class TC | TC, classes with IoU >= 0.05 ({count}) |")
    print("|---|---:|---:|---:|---:|")
    for name, m in models.items():
        print(f"| {name} | {100 * m['segmentation']['miou']:.1f} | {100 * m['temporal_consistency']['tc']:.1f} | "
              f"{percent(shared[name])} | {percent(segmented[name])} |")  # – where no class qualifies
    return {n: {"miou": m["segmentation"]["miou"], "tc": m["temporal_consistency"]["tc"], "shared_tc": shared[n],
                "segmented_tc": segmented[n]} for n, m in models.items()}


if __name__ == "__main__":
    main()
