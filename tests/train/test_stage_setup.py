"""Stage set-up: stage selection, freezing, schedules and the frame checks."""

from __future__ import annotations

import math

import pytest
import torch
from pydantic import ValidationError

from filterkit.errors import FilterkitError, RecipeError
from filterkit.recipe.schema import StageSpec
from filterkit.train.objectives import StageObjective
from filterkit.train.stages import (
    active_terms,
    build_optimizer,
    check_batch_norm,
    check_stage,
    freeze,
    lr_factor,
    select_stages,
)


def spec(**kw) -> StageSpec:
    base = {"name": "s", "frames": [-1, 0, 1], "losses": {"segmentation": 1.0}, "trainable": ["segmentation_decoder"],
            "optimizer": {"lr": 1e-3}, "batch_size": 2, "steps": 10}
    return StageSpec(**{**base, **kw})


def test_select_stages_by_index_and_name():
    stages = [spec(name="a"), spec(name="b"), spec(name="c")]
    assert select_stages(stages, None) == [0, 1, 2]
    assert select_stages(stages, 2) == [1]
    assert select_stages(stages, "3") == [2]
    assert select_stages(stages, "b") == [1]
    with pytest.raises(FilterkitError, match=r"^--stage 4: the recipe has no such stage; its stages: 1 \(a\), 2 "
                                             r"\(b\), 3 \(c\)$"):
        select_stages(stages, 4)
    with pytest.raises(FilterkitError, match=r"^--stage 'd': the recipe has no such stage; its"):
        select_stages(stages, "d")
    named = [spec(name="geometry"), spec(name="ego_filter")]
    with pytest.raises(FilterkitError, match=r"^--stage 'egofilter': the recipe has no such stage \(did you mean "
                                             r"'ego_filter'\?\); its stages: 1 \(geometry\), 2 \(ego_filter\)$"):
        select_stages(named, "egofilter")
    with pytest.raises(RecipeError, match="the recipe has no training stages"):
        select_stages([], None)


def test_freeze_sets_flags_modes_and_optimiser_params(two_module_filter):
    model = two_module_filter()
    f = freeze(model, spec(trainable=["segmentation_decoder"]), "stages.0")
    assert f.trainable == ("segmentation_decoder",) and f.frozen == ("image_encoder",)
    assert [p.requires_grad for p in model.encoder.parameters()] == [False] * 4
    assert all(p.requires_grad for p in model.decoder.parameters())
    assert not model.encoder.training and not model.encoder[1].training and model.decoder.training
    assert {id(p) for p in f.parameters} == {id(p) for p in model.decoder.parameters()}
    opt = build_optimizer(f.parameters, spec().optimizer)
    assert sum(len(g["params"]) for g in opt.param_groups) == 2


def test_one_clip_per_process_with_batch_norm(two_module_filter):
    model = two_module_filter()
    f = freeze(model, spec(trainable=["image_encoder", "segmentation_decoder"]), "stages.0")
    with pytest.raises(RecipeError, match=r"stages.0.batch_size: gives 1 clip per process, but the BatchNorm "
                                          r"layers of image_encoder train on batch statistics"):
        check_batch_norm(model, f, 1, "stages.0")
    check_batch_norm(model, f, 2, "stages.0")
    check_batch_norm(model, freeze(model, spec(), "stages.0"), 1, "stages.0")  # the decoder has no BatchNorm


def test_freeze_rejects_a_module_the_model_lacks(two_module_filter):
    with pytest.raises(RecipeError, match=r"stages.2.trainable: depth_decoder not in this model; it has "
                                          r"image_encoder, segmentation_decoder"):
        freeze(two_module_filter(), spec(trainable=["depth_decoder"]), "stages.2")


def test_lr_factor_warmup_cosine_and_step():
    f = lr_factor(spec(steps=6, schedule={"name": "cosine", "warmup_steps": 1, "min_lr_ratio": 0.1}))
    assert f(0) == 1.0  # warm-up: (0 + 1) / 1
    assert f(1) == pytest.approx(1.0)  # the cosine runs from step 1 (factor 1) to step 5 (min_lr_ratio)
    assert f(3) == pytest.approx(0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 0.5)))
    assert f(5) == pytest.approx(0.1)
    w = lr_factor(spec(schedule={"name": "constant", "warmup_steps": 4}))
    assert [w(i) for i in range(5)] == [0.25, 0.5, 0.75, 1.0, 1.0]
    s = lr_factor(spec(schedule={"name": "step", "step_size": 3, "gamma": 0.5}))
    assert [s(i) for i in (0, 2, 3, 6)] == [1.0, 1.0, 0.5, 0.25]


def test_scheduler_follows_lr_factor(two_module_filter):
    from filterkit.train.stages import build_scheduler

    model = two_module_filter()
    s = spec(schedule={"name": "constant", "warmup_steps": 2})
    opt = build_optimizer(list(model.parameters()), s.optimizer)
    sched = build_scheduler(opt, s)
    lrs = []
    for _ in range(3):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs == pytest.approx([5e-4, 1e-3, 1e-3])


def test_check_stage():
    check_stage(spec(), "stages.0")
    check_stage(spec(frames=[-5, -4, -3, -2, -1, 0], losses={"ego_photometric": 1.0}), "stages.2")
    with pytest.raises(RecipeError, match=r"stages.0.frames: needs the anchor frame, offset 0"):
        check_stage(spec(frames=[-1, 1]), "stages.0")
    with pytest.raises(RecipeError, match=r"stages.3.frames: temporal_consistency run\(s\) the causal filter"):
        check_stage(spec(frames=[-1, 0, 1], losses={"temporal_consistency": 1.0}), "stages.3")
    with pytest.raises(RecipeError, match=r"photometric warp\(s\) a source frame"):
        check_stage(spec(frames=[0], losses={"photometric": 1.0}), "stages.0")
    with pytest.raises(RecipeError, match=r"stages.1.flow_teacher: the residual_flow term distils a flow teacher"):
        check_stage(spec(frames=[-1, 0], losses={"residual_flow": 1.0}), "stages.1")
    with pytest.raises(RecipeError, match=r"stages.0.losses: every loss term has weight 0"):
        check_stage(spec(losses={"segmentation": 0.0}), "stages.0")
    with pytest.raises(RecipeError, match=r"stages.2.frames: ego_photometric run\(s\) the causal filter .* hold a "
                                          r"frame before it"):
        check_stage(spec(frames=[0], losses={"ego_photometric": 1.0}), "stages.2")


def test_frames_in_time_order_and_weights_not_negative():
    with pytest.raises(ValidationError, match=r"frame offsets must be distinct and in time order .* got \[0, -1, 1\]"):
        spec(frames=[0, -1, 1])
    with pytest.raises(ValidationError, match=r"frame offsets must be distinct"):
        spec(frames=[-1, 0, 0])
    with pytest.raises(ValidationError, match=r"greater than or equal to 0"):
        spec(losses={"segmentation": -1.0})


def test_a_stage_that_synthesises_views_segments_its_anchor_per_frame():
    """On the causal pair of eq. 1 the anchor is still segmented from its own features; a stage without view
    synthesis on a causal clip segments through the unrolled filter (stage 4)."""
    stage_1 = {"segmentation": 1.0, "photometric": 2.0}
    assert not StageObjective(None, spec(frames=[-1, 0], losses=stage_1), None).unrolled_segmentation
    assert StageObjective(None, spec(frames=[-2, -1, 0], losses={"segmentation": 1.0}), None).unrolled_segmentation
    assert not StageObjective(None, spec(frames=[-1, 0, 1], losses={"segmentation": 1.0}), None).unrolled_segmentation


def test_zero_weight_turns_a_term_off():
    assert active_terms(spec(losses={"segmentation": 0.0, "photometric": 2.0})) == {"photometric": 2.0}


def test_adam_and_sgd_options(two_module_filter):
    params = list(two_module_filter().parameters())
    sgd = build_optimizer(params, spec(optimizer={"name": "sgd", "lr": 0.1, "momentum": 0.5}).optimizer)
    assert isinstance(sgd, torch.optim.SGD) and sgd.param_groups[0]["momentum"] == 0.5
    adamw = build_optimizer(params, spec(optimizer={"name": "adamw", "lr": 0.1, "weight_decay": 0.01}).optimizer)
    assert isinstance(adamw, torch.optim.AdamW) and adamw.param_groups[0]["weight_decay"] == 0.01
