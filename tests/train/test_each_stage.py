"""Each stage of the tiny recipe for a few steps: finite losses, its trainable modules change, the frozen ones do
not (bitwise, parameters and BatchNorm statistics); the flow-only filter's distillation."""

from __future__ import annotations

import json
import math

import pytest
import torch

from filterkit.data.sample import collate_clips
from filterkit.geometry import backward_warp, forward_warp
from filterkit.losses import flow_distillation_loss, min_reprojection_loss
from filterkit.recipe.load import load_recipe
from filterkit.registry import build
from filterkit.train import checkpoint as ckpt
from filterkit.train.data import build_dataset
from filterkit.train.engine import build_model
from filterkit.train.loop import run_stage
from filterkit.train.objectives import StageObjective
from filterkit.train.validate import validate


@pytest.mark.parametrize("index", [0, 1, 2, 3])
def test_stage_trains_its_modules_only(tiny_recipe, module_of, make_run, index):
    recipe = load_recipe(tiny_recipe(steps=2))
    if index >= len(recipe.stages):
        pytest.skip(f"the tiny recipe has {len(recipe.stages)} stages")
    spec = recipe.stages[index]
    model = build_model(recipe, torch.device("cpu"))
    before = {k: v.clone() for k, v in model.state_dict().items()}
    summary = run_stage(make_run(recipe), model, index)

    lines = [json.loads(x) for x in (recipe.output.dir / "metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in lines] == [1, 2]
    for line in lines:
        assert all(math.isfinite(line[term]) for term in spec.losses), line
    assert summary["skipped"] == 0 and set(summary["loss"]) >= set(spec.losses)

    prefixes = ckpt.module_prefixes(model)
    changed = {m: False for m in spec.trainable}
    for key, value in model.state_dict().items():
        module = module_of(prefixes, key)
        if module in spec.trainable:
            changed[module] |= not torch.equal(value, before[key])
        else:
            assert torch.equal(value, before[key]), f"{key} of frozen {module} changed in stage {spec.name}"
    assert all(changed.values()), f"trainable modules that did not change: {[m for m, c in changed.items() if not c]}"
    final = torch.load(recipe.output.dir / spec.name / "final.pt", weights_only=True)
    assert final["complete"] and final["step"] == 2 and final["stage"] == spec.name


def test_a_flow_only_filter_distils_the_whole_flow_from_the_previous_frame(tiny_recipe, make_run):
    """Without ego-motion compensation the flow decoder aligns ``x_{t-1}`` itself with ``x_t``."""
    recipe = load_recipe(tiny_recipe(
        steps=2, model={"predict": [{"name": "flow"}]},
        stages=[{"name": "residual_flow", "flow_teacher": {"name": "ground_truth", "args": {"kind": "flow"}}},
                {"name": "ego_filter", "skip": True}]))
    model = build_model(recipe, torch.device("cpu"))
    spec = recipe.stages[1]
    clip = collate_clips([build_dataset(recipe.data, "train", spec.frames, 0, True)[0]])
    with torch.no_grad():
        source, valid = StageObjective(model.eval(), spec).rollout(clip).flow_source_image(1, "residual_flow")
    assert torch.equal(source, clip.images[:, 0]) and bool((valid == 1).all())

    before = {k: v.clone() for k, v in model.residual_flow_decoder.state_dict().items()}
    summary = run_stage(make_run(recipe), model, 1)
    assert math.isfinite(summary["loss"]["residual_flow"])
    assert any(not torch.equal(v, before[k]) for k, v in model.residual_flow_decoder.state_dict().items())


def test_the_teacher_compares_the_frame_the_flow_decoder_compared(tiny_recipe):
    """``L_Flow``'s source is the ``x^_t`` the pixel flow decoder saw, moved by the ego step as it moves every map
    (here without crack filling), not one the rollout warps again its own way."""
    recipe = load_recipe(tiny_recipe(steps=2, model={"predict": [
        {"name": "ego", "args": {"depth_stride": 1, "fill_cracks": False}}, {"name": "object"}]}))
    model, spec = build_model(recipe, torch.device("cpu")).eval(), recipe.stages[1]
    clip = collate_clips([build_dataset(recipe.data, "train", spec.frames, 0, False)[0]])
    with torch.no_grad():
        r = StageObjective(model, spec).rollout(clip)
        source, valid = r.flow_source_image(1, "residual_flow")
        rewarped, _ = r.ego_warped_image(1, "residual_flow")  # with the cracks filled
    out = r.outputs[1]
    assert source is out.flow_source and valid is out.flow_source_valid and source.shape == clip.images[:, 0].shape
    assert not torch.equal(source, rewarped)


def test_the_rollout_warps_with_the_depth_the_ego_step_moved_the_frame_with(tiny_recipe):
    """At the state's stride (``depth_stride: null``) the ego step moves the frame with its depth upsampled; the
    ``D(s_{t-1})`` of ``L_Ego`` and of the teacher's displacement is that depth, not another decoding."""
    recipe = load_recipe(tiny_recipe(steps=2, model={"predict": [
        {"name": "ego", "args": {"depth_stride": None, "fill_cracks": False}}, {"name": "object"}]}))
    model, spec = build_model(recipe, torch.device("cpu")).eval(), recipe.stages[1]
    clip = collate_clips([build_dataset(recipe.data, "train", spec.frames, 0, False)[0]])
    with torch.no_grad():
        r = StageObjective(model, spec).rollout(clip)
        out = r.outputs[1]
        rewarped, valid = forward_warp(clip.images[:, 0], r.warp_depth(1), out.pose, clip.K, fill_cracks=False)
        decoded = model.estimate_depth(r.outputs[0].state, r.outputs[0].features, (1,)).depth[1]
    assert r.warp_depth(1) is out.warp_depth and not torch.allclose(decoded, out.warp_depth, rtol=0.01)
    # the step's K is scaled to the state grid and back: a point within a rounding of a pixel's edge may land on the
    # next pixel
    differ = (rewarped - out.flow_source).abs().amax(1) > 1e-4
    assert differ.float().mean() < 0.002 and ((valid > 0) != (out.flow_source_valid > 0)).float().mean() < 0.002


def test_validation_decodes_only_what_it_measures(tiny_recipe):
    """Stage 4's validation scores the filter's segmentation; the propagated one only ``L_TC`` reads."""
    recipe = load_recipe(tiny_recipe(steps=2))
    model, spec = build_model(recipe, torch.device("cpu")), recipe.stages[3]
    clip = collate_clips([build_dataset(recipe.data, "val", spec.frames, 0, False)[0]])
    decoded = []
    model.segmentation_decoder.register_forward_hook(lambda *a: decoded.append(1))
    assert "miou" in validate(StageObjective(model, spec), [clip], torch.device("cpu"))
    assert len(decoded) == len(spec.frames)  # y_t of every frame, no y~_t


def test_the_ground_truth_teacher_aligns_the_ego_warped_frame_with_the_current_one(tiny_recipe):
    """Stage 2's target is the misalignment the filter's own ego warp leaves (paper eq. 5's teacher on ``x^_t``):
    the ego-warped frame moved by it matches ``x_t`` far better than unmoved or moved by the true object motion."""
    # the untrained pose head with six free numbers moves the frame sideways too, so that its misalignment is
    # everywhere and well above the forward warp's rounding
    recipe = load_recipe(tiny_recipe(steps=2, model={"pose_head": {"args": {"motion": "free"}}}))
    model, spec = build_model(recipe, torch.device("cpu")).eval(), recipe.stages[1]
    clip = collate_clips([build_dataset(recipe.data, "train", spec.frames, 0, False)[i] for i in range(2)])
    error = {}
    for kind in ("flow", "residual_flow"):
        r = StageObjective(model, spec, build("flow_teachers", "ground_truth", {"kind": kind})).rollout(clip)
        with torch.no_grad():
            warped, valid = r.ego_warped_image(1, "residual_flow")
            flow = r.teacher_flow(1, "residual_flow")
            aligned, inside = backward_warp(warped, flow)
            both = ((backward_warp(valid, flow)[0] * inside > 0.99) & (valid > 0)).expand_as(warped)
            error[kind] = (aligned - clip.images[:, 1]).abs()[both].mean().item()
            error["none"] = (warped - clip.images[:, 1]).abs()[valid.expand_as(warped) > 0].mean().item()
    # measured: 0.031 against 0.061 unmoved and 0.061 moved by the true object motion (the random depth's misalignment
    # is everywhere); what is left is the forward warp's rounding of each point to its nearest pixel
    assert error["flow"] < 0.6 * error["none"] and error["flow"] < 0.6 * error["residual_flow"], error


def test_a_flow_head_that_reads_pixels_compares_the_ego_warped_frame_with_the_current_one(tiny_recipe, make_run):
    """The pixel flow head sees what its teacher sees, ``x^_t`` (the rollout's, from the same depth and pose) and
    ``x_t``, without the gradient of the depth and pose that moved it, and stage 2 trains it."""
    head = {"name": "pixels", "args": {"encoder_channels": [4, 4, 8, 8], "feature_channels": 8,
                                       "hidden_channels": 8, "context_channels": 8, "corr_levels": 2,
                                       "iterations": 2}}
    recipe = load_recipe(tiny_recipe(steps=2, model={"flow_head": head}))
    model, spec = build_model(recipe, torch.device("cpu")).eval(), recipe.stages[1]
    clip = collate_clips([build_dataset(recipe.data, "train", spec.frames, 0, False)[0]])
    seen = []
    hook = model.residual_flow_decoder.register_forward_hook(lambda module, inputs, output: seen.append(inputs))
    warped, _ = StageObjective(model, spec).rollout(clip).ego_warped_image(1, "residual_flow")
    hook.remove()
    ((source, target),) = seen
    assert torch.equal(target, clip.images[:, 1])
    assert torch.allclose(source, warped, atol=1e-6) and (source - clip.images[:, 0]).abs().mean() > 1e-3
    assert warped.requires_grad and not source.requires_grad

    before = {k: v.clone() for k, v in model.residual_flow_decoder.state_dict().items()}
    summary = run_stage(make_run(recipe), model.train(), 1)
    assert math.isfinite(summary["loss"]["residual_flow"])
    assert any(not torch.equal(v, before[k]) for k, v in model.residual_flow_decoder.state_dict().items())


def test_the_ego_filter_stage_decodes_each_state_once_and_no_segmentation(tiny_recipe):
    """Stage 3's ``L_Ego`` warps with the full-resolution depth the ego step decoded (no second decoding) and,
    reading no segmentation, runs no segmentation decoder; its value is that of decoding everything."""
    recipe = load_recipe(tiny_recipe(steps=2))
    model, spec = build_model(recipe, torch.device("cpu")).eval(), recipe.stages[2]
    assert set(spec.losses) == {"ego_photometric"} and model.predict_steps[0].depth_stride == 1
    clip = collate_clips([build_dataset(recipe.data, "train", spec.frames, 0, False)[i] for i in range(2)])
    calls = {"depth_decoder": 0, "segmentation_decoder": 0}
    hooks = [getattr(model, name).register_forward_hook(lambda *a, n=name: calls.__setitem__(n, calls[n] + 1))
             for name in calls]
    with torch.no_grad():
        loss = StageObjective(model, spec)(clip)["ego_photometric"]
    for hook in hooks:
        hook.remove()
    T = len(spec.frames)
    assert calls == {"depth_decoder": T - 1, "segmentation_decoder": 0}
    terms = []
    with torch.no_grad():
        outputs = model(clip.images, clip.K)
        for t in range(1, T):
            depth = model.estimate_depth(outputs[t - 1].state, outputs[t - 1].features, (1,)).depth[1]
            warped, valid = forward_warp(clip.images[:, t - 1], depth, outputs[t].pose, clip.K)
            terms.append(min_reprojection_loss([warped], [valid], [clip.images[:, t - 1]], clip.images[:, t]))
    assert torch.allclose(loss, torch.stack(terms).mean(), rtol=1e-5)


def test_the_residual_flow_term_follows_the_stages_flow_loss(tiny_recipe):
    stages = [{"name": "residual_flow", "flow_loss": {"moving_threshold": 0.5}}]
    recipe = load_recipe(tiny_recipe(steps=2, stages=stages))
    model, balanced = build_model(recipe, torch.device("cpu")).eval(), recipe.stages[1]
    plain = balanced.model_copy(update={"flow_loss": balanced.flow_loss.model_copy(update={"moving_threshold": None})})
    clip = collate_clips([build_dataset(recipe.data, "train", balanced.frames, 0, True)[i] for i in range(2)])
    teacher = build("flow_teachers", balanced.flow_teacher.name, balanced.flow_teacher.args)
    with torch.no_grad():
        for spec, threshold in ((balanced, 0.5), (plain, None)):
            objective = StageObjective(model, spec, teacher)
            r = objective.rollout(clip)
            expected = torch.stack([
                flow_distillation_loss(r.residual_flow(t, "residual_flow"), r.teacher_flow(t, "residual_flow"),
                                       r.flow_source_image(t, "residual_flow")[1], threshold)
                for t in range(1, r.T)]).mean()
            assert objective(clip)["residual_flow"].item() == pytest.approx(expected.item(), rel=1e-6)


def test_the_photometric_term_follows_the_stages_photometric_loss(tiny_recipe):
    stages = [{"name": "geometry", "photometric_loss": {"match_gain": True}}]
    recipe = load_recipe(tiny_recipe(steps=2, stages=stages))
    model, matched = build_model(recipe, torch.device("cpu")).eval(), recipe.stages[0]
    plain = matched.model_copy(update={"photometric_loss": matched.photometric_loss.model_copy(
        update={"match_gain": False})})
    clip = collate_clips([build_dataset(recipe.data, "train", matched.frames, 0, True)[i] for i in range(2)])
    values = []
    with torch.no_grad():
        for spec in (matched, plain):
            objective = StageObjective(model, spec)
            r = objective.rollout(clip)
            warped, valid = zip(*(r.synthesised_anchor(s) for s in r.sources))
            sources = [clip.images[:, s] for s in r.sources]
            torch.manual_seed(0)
            expected = min_reprojection_loss(list(warped), list(valid), sources, clip.images[:, r.anchor],
                                             match_gain=spec.photometric_loss.match_gain)
            torch.manual_seed(0)
            values.append(objective(clip)["photometric"].item())
            assert values[-1] == pytest.approx(expected.item(), rel=1e-6)
    assert values[0] != pytest.approx(values[1], rel=1e-3)  # the frames' gains differ (the camera nuisance)
