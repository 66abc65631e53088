"""Each stage of the tiny recipe for a few steps: finite losses, its trainable modules change, the frozen ones do
not (bitwise, parameters and BatchNorm statistics)."""

from __future__ import annotations

import json
import math

import pytest
import torch

from filterkit.recipe.load import load_recipe
from filterkit.train import checkpoint as ckpt
from filterkit.train.engine import _build_model
from filterkit.train.loop import run_stage


@pytest.mark.parametrize("index", [0, 1, 2, 3])
def test_stage_trains_its_modules_only(tiny_recipe, module_of, make_run, index):
    recipe = load_recipe(tiny_recipe(steps=2))
    if index >= len(recipe.stages):
        pytest.skip(f"the tiny recipe has {len(recipe.stages)} stages")
    spec = recipe.stages[index]
    model = _build_model(recipe, torch.device("cpu"))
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
