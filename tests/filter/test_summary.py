"""Parameter counts per paper module: within 20% of the paper's tables for both Cityscapes variants."""

from __future__ import annotations

import json

import pytest
from tiny_recipes import REPO

from filterkit.filter.build import build_filter
from filterkit.filter.paper_modules import PAPER_MODULES
from filterkit.filter.summary import PAPER_PARAMETERS, format_parameters, module_parameters
from filterkit.recipe import load_recipe


@pytest.mark.parametrize("recipe, variant", [
    ("mcds_vss_r18.yaml", "deeplabv3plus_r18"),
    ("mcds_vss_hrnet18.yaml", "hrnetv2_w18"),
])
def test_cityscapes_models_match_the_paper_tables(recipe, variant):
    counts = module_parameters(build_filter(load_recipe(REPO / "recipes/cityscapes" / recipe).model))
    assert list(counts) == [*PAPER_MODULES, "total"]
    assert counts["total"] == sum(counts[m] for m in PAPER_MODULES)
    paper = PAPER_PARAMETERS[variant]
    for name, n in counts.items():
        assert 0.8 <= n / paper[name] <= 1.2, (name, n, paper[name])
    assert json.loads(json.dumps(counts)) == counts
    table = format_parameters(counts, paper)
    assert table.splitlines()[0].split() == ["module", "parameters", "paper", "ours", "/", "paper"]
    assert len(table.splitlines()) == len(PAPER_MODULES) + 2


def test_absent_modules_count_zero():
    counts = module_parameters(build_filter(load_recipe(REPO / "recipes/cityscapes/ablations/per_frame.yaml").model))
    assert counts["residual_flow_decoder"] == 0 and counts["feature_fusion"] == 0
    assert counts["depth_decoder"] > 0 and counts["total"] == sum(counts[m] for m in PAPER_MODULES)
