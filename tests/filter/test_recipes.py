"""Every shipped recipe builds and runs a 6-frame clip (at a tiny size); the paper's settings are in them."""

from __future__ import annotations

import pytest
import torch
from tiny_recipes import RECIPES, REPO, tiny_recipe

from filterkit.filter.build import build_filter
from filterkit.recipe import load_recipe

B, H, W, T = 1, 32, 64, 6
CITYSCAPES = REPO / "recipes/cityscapes"


@pytest.mark.parametrize("path", RECIPES, ids=lambda p: str(p.relative_to(REPO / "recipes")))
@torch.no_grad()
def test_every_recipe_runs_a_clip(path, tmp_path):
    recipe = tiny_recipe(path, tmp_path)
    model = build_filter(recipe.model).eval()
    steps = [s.name for s in recipe.model.predict]
    C, s = model.image_encoder.feature_info.channels, model.stride
    K = torch.tensor([[25.0, 0.0, 31.5], [0.0, 25.0, 15.5], [0.0, 0.0, 1.0]]).expand(B, 3, 3)
    outs = model(torch.rand(B, T, 3, H, W), K)
    assert len(outs) == T
    flow = model.residual_flow_decoder  # a head that reads pixels estimates on a grid of its own stride
    f = recipe.model.flow_head.args.stride if flow is not None and flow.reads_pixels else s
    expected = {
        "logits": (B, 19, H, W), "state": (B, C, H // s, W // s),
        "logits_propagated": (B, 19, H, W) if steps else None,
        "depth": (B, 1, H // s, W // s) if "ego" in steps else None,
        "pose": (B, 4, 4) if "ego" in steps else None,
        "pose_vec": (B, 6) if "ego" in steps else None,
        "ego_warped": (B, C, H // s, W // s) if "ego" in steps else None,
        "residual_flow": (B, 2, H // f, W // f) if {"object", "flow"} & set(steps) else None,
        "object_warped": (B, C, H // s, W // s) if {"object", "flow"} & set(steps) else None,
        "update_gate": (B, C, H // s, W // s) if recipe.model.fusion.name == "gate" else None,
    }
    for t, out in enumerate(outs):
        for name, shape in expected.items():
            value = getattr(out, name)
            if t == 0 and name not in ("logits", "state") or shape is None:
                assert value is None, (t, name)
            else:
                assert value.shape == shape and value.dtype == torch.float32, (t, name, value.shape)
                assert torch.isfinite(value).all(), (t, name)
    if recipe.model.fusion.name == "gate":
        gate = outs[-1].update_gate
        assert 0 <= gate.min() and gate.max() <= 1


def _recipe(name: str):
    return load_recipe(CITYSCAPES / name)


@pytest.mark.parametrize("name, steps, fusion, flow_head", [
    ("mcds_vss_r18.yaml", ["ego", "object"], "gate", "lite_raft"),
    ("ablations/per_frame.yaml", [], "replace", None),
    ("ablations/convgru.yaml", [], "convgru", None),
    ("ablations/flow_only.yaml", ["flow"], "gate", "lite_raft"),
    ("ablations/geom_only.yaml", ["ego"], "gate", None),
])
def test_ablations_are_filter_designs(name, steps, fusion, flow_head):
    model = _recipe(name).model
    assert [s.name for s in model.predict] == steps
    assert model.fusion.name == fusion
    assert (model.flow_head.name if model.flow_head else None) == flow_head
    assert model.backbone.name == "deeplabv3plus" and model.backbone.args.model == "resnet18"


@pytest.mark.parametrize("name, backbone, geometry", [
    ("ablations/seg_only.yaml", "deeplabv3plus", False),  # "ResNet18"
    ("ablations/per_frame.yaml", "deeplabv3plus", True),  # "ResNet18 + SSL"
    ("ablations/seg_only_hrnet18.yaml", "hrnetv2", False),  # "HRNetV2"
    ("ablations/per_frame_hrnet18.yaml", "hrnetv2", True),  # "HRNetV2 + SSL"
])
def test_the_model_ablations_are_per_frame_models_with_or_without_geometry(name, backbone, geometry):
    recipe = _recipe(name)
    assert recipe.model.backbone.name == backbone and recipe.model.predict == []
    assert recipe.model.fusion.name == "replace" and recipe.model.flow_head is None
    assert (recipe.model.depth_head is not None, recipe.model.pose_head is not None) == (geometry, geometry)
    [stage] = recipe.stages
    assert {t for t, w in stage.losses.items() if w > 0} == (
        {"segmentation", "photometric", "smoothness"} if geometry else {"segmentation"})
    build_filter(recipe.model)  # every trainable module is in the model


def test_cityscapes_stages_follow_the_paper_table():
    for name in ("mcds_vss_r18.yaml", "mcds_vss_hrnet18.yaml"):
        recipe = _recipe(name)
        assert (recipe.model.min_depth, recipe.model.max_depth) == (0.1, 100.0)
        table = [(s.optimizer.lr, s.batch_size, len(s.frames), s.losses) for s in recipe.stages]
        assert table == [
            (2e-4, 12, 3, {"segmentation": 1.0, "photometric": 2.0, "smoothness": 2e-5}),  # lambda_D = 2, 1e-5
            (1e-4, 4, 2, {"residual_flow": 1.0}),
            (8e-5, 8, 6, {"ego_photometric": 1.0}),
            (8e-5, 4, 6, {"segmentation": 1.0, "temporal_consistency": 1.0}),  # lambda_TC = 1
        ]
        assert recipe.stages[1].trainable == ["residual_flow_decoder"]
        assert recipe.stages[3].trainable == ["feature_fusion", "segmentation_decoder"]
        assert recipe.stages[-1].frames[-1] == 0  # the annotated frame ends the clip: the filter is causal
