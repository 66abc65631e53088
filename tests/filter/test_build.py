"""Building a filter: requirements of predict steps, plugins that do not implement their interface."""

from __future__ import annotations

import copy
import subprocess
import sys
from importlib.metadata import EntryPoint
from types import SimpleNamespace

import pytest
import torch
from torch import nn
from tiny_recipes import REPO, tiny_recipe

from filterkit.errors import FilterkitError, PluginLoadError
from filterkit.filter.build import build_filter, channels_last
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


SHORTCUT = """
import copy, torch
from torch import nn
from filterkit.filter.build import channels_last
torch.manual_seed(0)
reference = nn.Sequential(nn.Conv2d(3, 4, 3, padding=1), nn.InstanceNorm2d(4), nn.Conv2d(4, 8, 1, stride=2))
net = channels_last(copy.deepcopy(reference))
x = torch.rand(2, 3, 32, 64)
for model in (reference, net):
    for _ in range(5):
        model.zero_grad()
        model(x.to(memory_format=torch.channels_last)).square().sum().backward()
print(max((a.grad - b.grad).abs().max().item() for a, b in zip(reference.parameters(), net.parameters())))
"""


def test_strided_1x1_convolutions_of_few_channels_stay_contiguous():
    """oneDNN's CPU backward of a strided 1x1 convolution of 2-7 channels in channels-last corrupts the heap (RAFT's
    downsampling shortcut); those convolutions keep contiguous weights and inputs, the others are channels-last."""
    net = channels_last(nn.Sequential(nn.Conv2d(3, 4, 3), nn.Conv2d(4, 8, 1, stride=2), nn.Conv2d(8, 16, 1, stride=2),
                                      nn.Conv2d(4, 8, 1)))
    assert net[0].weight.stride() == (27, 1, 9, 3)  # channels-last
    assert net[1].weight.stride() == (4, 1, 1, 1)  # contiguous
    assert net[2].weight.stride() == (8, 1, 8, 8) and net[3].weight.stride() == (4, 1, 4, 4)
    run = subprocess.run([sys.executable, "-c", SHORTCUT], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr[-2000:]
    assert float(run.stdout) < 1e-4  # the gradients of contiguous weights
