"""Building a filter: requirements of predict steps, plugins that do not implement their interface."""

from __future__ import annotations

import copy
from importlib.metadata import EntryPoint
from types import SimpleNamespace

import pytest
import torch
from torch import nn
from tiny_recipes import REPO, tiny_recipe

from filterkit.errors import FilterkitError, PluginLoadError
from filterkit.filter.build import build_filter
from filterkit.registry import Registry, default_registry


def test_a_step_without_the_parts_it_needs_is_an_error(tmp_path):
    spec = tiny_recipe(REPO / "recipes/cityscapes/ablations/geom_only.yaml", tmp_path).model
    assert [type(s).__name__ for s in build_filter(spec).predict_steps] == ["EgoCompensation"]
    with pytest.raises(FilterkitError, match="step EgoCompensation needs the filter's depth_decoder; add "
                                             "model.depth_head to the recipe"):
        build_filter(spec.model_copy(update={"depth_head": None}))
    with pytest.raises(FilterkitError, match="this filter has no residual_flow_decoder: add model.flow_head"):
        build_filter(spec).estimate_residual_flow(None, None)


def test_a_plugin_that_is_not_its_interface_is_reported(tmp_path):
    spec = tiny_recipe(REPO / "recipes/cityscapes/ablations/per_frame.yaml", tmp_path).model
    real = default_registry()

    def entry_points(group):
        if group == "filterkit.backbones":  # a flow teacher registered as a backbone
            return [EntryPoint("dis", "filterkit_plugins.dis_teacher:DISFlow", group)]
        return real._entry_points(group=group)

    with pytest.raises(PluginLoadError, match="model.backbone: plugin 'dis' of group 'filterkit.backbones' built a "
                                              "DISFlow, which is not a filterkit.filter.interfaces.ImageEncoder"):
        build_filter(spec.model_copy(update={"backbone": SimpleNamespace(name="dis", args={})}),
                     Registry(entry_points))


def test_the_weights_are_channels_last_and_compute_what_contiguous_ones_do(tmp_path):
    torch.manual_seed(0)
    model = build_filter(tiny_recipe(REPO / "recipes/synthetic/mcds_vss.yaml", tmp_path).model).eval()
    convolutions = [m.weight for m in model.modules() if isinstance(m, nn.Conv2d)]
    assert convolutions and all(w.is_contiguous(memory_format=torch.channels_last) for w in convolutions)
    contiguous = copy.deepcopy(model).to(memory_format=torch.contiguous_format)
    assert all(m.weight.is_contiguous() for m in contiguous.modules() if isinstance(m, nn.Conv2d))
    image = torch.rand(2, 3, 64, 128)
    with torch.no_grad():
        ours, theirs = model.encode(image), contiguous.encode(image)
        torch.testing.assert_close(ours.h, theirs.h, atol=1e-5, rtol=1e-4)
        torch.testing.assert_close(model.decode_segmentation(ours.h, ours),
                                   contiguous.decode_segmentation(theirs.h, theirs), atol=1e-5, rtol=1e-4)
