"""A third-party backbone (tests/sample_plugin) plugs into the filter through a recipe alone."""

from __future__ import annotations

import torch
import yaml
from tiny_recipes import REPO, TINY_ARGS

from filterkit.filter.build import build_filter
from filterkit.recipe import load_recipe
from filterkit.registry import Registry
from tests.conftest import write_distribution


def test_a_third_party_backbone_plugs_in_through_a_recipe(tmp_path, on_sys_path):
    on_sys_path(REPO / "tests/sample_plugin")
    on_sys_path(write_distribution(tmp_path / "dist", "filterkit-sample-plugin", {
        "filterkit.backbones": {"sample_convnet": "filterkit_sample_plugin.convnet:SampleConvNet"}}))
    recipe = tmp_path / "sample.yaml"
    recipe.write_text(yaml.safe_dump({
        "extends": str(REPO / "recipes/cityscapes/mcds_vss_r18.yaml"),
        "model": {"backbone": {"name": "sample_convnet", "args": {"width": 4}},
                  **{key: {"args": TINY_ARGS[(key, name)]} for key, name in [
                      ("seg_head", "deeplabv3plus"), ("depth_head", "mcds_vss"), ("pose_head", "mcds_vss"),
                      ("flow_head", "lite_raft")]}},
    }))
    registry = Registry()
    model = build_filter(load_recipe(recipe, registry).model, registry).eval()
    assert type(model.image_encoder).__name__ == "SampleConvNet"
    K = torch.tensor([[50.0, 0.0, 63.5], [0.0, 50.0, 31.5], [0.0, 0.0, 1.0]]).expand(2, 3, 3)
    with torch.no_grad():
        outs = model(torch.rand(2, 3, 3, 64, 128), K)
    assert outs[-1].logits.shape == (2, 19, 64, 128)
    assert outs[-1].state.shape == outs[-1].object_warped.shape == (2, 16, 8, 16)  # 4 * width channels at stride 8
