"""Starting another recipe's filter from the modules a checkpoint has trained (ablations, the per-frame model)."""

from __future__ import annotations

import pytest
import torch

from filterkit.errors import CheckpointError
from filterkit.filter.build import build_filter
from filterkit.recipe import load_recipe
from filterkit.train.checkpoint import load_trained_modules, module_prefixes, trained_modules
from filterkit.train.engine import train
from tests.conftest import REPO

TINY = REPO / "recipes" / "synthetic" / "tiny.yaml"


@pytest.fixture(scope="module")
def stage1(tmp_path_factory):
    recipe = load_recipe(TINY)
    result = train(recipe, TINY, stage=1, output=tmp_path_factory.mktemp("tiny"))
    return result["final_checkpoint"]


def _derived(tmp_path, body: str):
    path = tmp_path / "derived.yaml"
    path.write_text(f"extends: {TINY}\n{body}")
    return build_filter(load_recipe(path).model)


def test_stage1_trained_modules_come_from_the_recipe(stage1):
    checkpoint = torch.load(stage1, weights_only=True)
    assert trained_modules(checkpoint) == sorted(load_recipe(TINY).stages[0].trainable)


def test_per_frame_model_gets_exactly_the_trained_modules(stage1, tmp_path):
    model = _derived(tmp_path, "model:\n  flow_head: null\n  predict: []\n  fusion: {name: replace}\n")
    before = {k: v.clone() for k, v in model.state_dict().items()}
    loaded = load_trained_modules(model, stage1)
    assert loaded == sorted(load_recipe(TINY).stages[0].trainable)
    saved = torch.load(stage1, weights_only=True)["model"]
    prefixes = module_prefixes(model)
    for key, value in model.state_dict().items():
        owner = max(((len(p), m) for m, p in prefixes.items() if key.startswith(p + ".")), default=(0, None))[1]
        expected = saved[key] if owner in loaded else before[key]
        assert torch.equal(value, expected), key


def test_a_trained_module_that_does_not_fit_is_an_error(stage1, tmp_path):
    model = _derived(tmp_path, "model:\n  depth_head: {args: {channels: [16, 16, 8, 8, 4]}}\n")
    with pytest.raises(CheckpointError, match=r"trained modules do not fit this model: depth_decoder\n  "
                                              r"depth_decoder: 5 problem\(s\), e.g. '[\w.]+' has shape \(8,\) in "
                                              r"the checkpoint, \(4,\) here"):
        load_trained_modules(model, stage1)
