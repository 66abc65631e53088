"""``train()`` end to end on the tiny recipe: the output layout, the chain of stages, refusals and resume."""

from __future__ import annotations

import json
import math
import shutil

import pytest
import torch

from filterkit.errors import CheckpointError, RecipeError
from filterkit.filter.build import build_filter
from filterkit.recipe.load import load_recipe
from filterkit.train import checkpoint as ckpt
from filterkit.train.engine import train
from filterkit.train.stages import lr_factor


def test_all_stages_chain_and_lay_out_the_output(tiny_recipe, tmp_path, capsys):
    path = tiny_recipe(steps=2)
    recipe = load_recipe(path)
    out = tmp_path / "out"
    determinism = torch.are_deterministic_algorithms_enabled()
    result = train(recipe, path)
    names = [s.name for s in recipe.stages]
    assert list(result["stages"]) == names
    assert result["final_checkpoint"] == str(out / names[-1] / "final.pt")
    assert (out / "recipe.yaml").read_text().startswith("seed:")

    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [(x["stage_index"], x["step"]) for x in lines] == [(i + 1, s) for i in range(len(names)) for s in (1, 2)]
    for line, spec in zip(lines, [s for s in recipe.stages for _ in (1, 2)]):
        assert set(spec.losses) | {"loss", "lr", "samples_per_s", "skipped"} <= set(line)
        assert line["loss"] == pytest.approx(sum(w * line[k] for k, w in spec.losses.items()))
        assert line["samples_per_s"] > 0 and math.isfinite(line["loss"])

    for i, spec in enumerate(recipe.stages):  # the rate each logged step trained with
        logged = [x["lr"] for x in lines if x["stage_index"] == i + 1]
        assert logged == pytest.approx([spec.optimizer.lr * lr_factor(spec)(step) for step in (0, 1)])
        final = torch.load(out / spec.name / "final.pt", weights_only=True)
        assert (final["stage"], final["stage_index"], final["step"], final["complete"]) == (spec.name, i, 2, True)
        assert final["recipe_hash"] == ckpt.recipe_hash(final["recipe"])
        summary = json.loads((out / spec.name / "summary.json").read_text())
        assert summary["wall_s"] > 0 and summary["steps"] == 2
        if i:  # each stage starts from the previous final: its frozen modules hold the previous weights
            before = torch.load(out / recipe.stages[i - 1].name / "final.pt", weights_only=True)["model"]
            frozen = [m for m in final["module_prefixes"] if m not in spec.trainable]
            prefix = final["module_prefixes"][frozen[0]] + "."
            keys = [k for k in before if k.startswith(prefix)]
            assert keys and all(torch.equal(before[k], final["model"][k]) for k in keys)

    assert torch.are_deterministic_algorithms_enabled() == determinism  # the run's numerics are restored
    written = (out / "recipe.yaml").read_text()
    other = recipe.model_copy(update={"seed": recipe.seed + 1})
    with pytest.raises(CheckpointError, match="already holds checkpoints of stage 1; pass --resume"):
        train(other, path)
    assert (out / "recipe.yaml").read_text() == written  # the refused run wrote nothing
    capsys.readouterr()
    again = train(recipe, path, resume=True)
    assert all(s.get("resumed_complete") for s in again["stages"].values())
    said = capsys.readouterr().out
    assert f"stage 1 '{recipe.stages[0].name}': finished in an earlier run" in said
    assert f"every stage was finished in an earlier run: nothing to train in {out}" in said
    reseeded = tiny_recipe("reseeded.yaml", steps=2, seed=recipe.seed + 1)  # the same output folder
    with pytest.raises(RecipeError, match=rf"reseeded.yaml:\d+: seed: is {recipe.seed + 1}, but .*final.pt was "
                                          rf"trained with {recipe.seed}: resume with the recipe it was trained with"):
        train(load_recipe(reseeded), reseeded, resume=True)
    assert (out / "recipe.yaml").read_text() == written  # the refused resume wrote nothing
    shutil.rmtree(out / recipe.stages[1].name)  # stage 2 to train again, from stage 1's final.pt of the old seed
    with pytest.raises(RecipeError, match=rf"reseeded.yaml:\d+: seed: is {recipe.seed + 1}, but "
                                          rf".*{recipe.stages[0].name}/final.pt was trained with {recipe.seed}"):
        train(load_recipe(reseeded), reseeded, stage=2, resume=True)


def test_a_later_stage_needs_the_previous_final(tiny_recipe, tmp_path):
    path = tiny_recipe()
    recipe = load_recipe(path)
    if len(recipe.stages) < 2:
        pytest.skip("needs two stages")
    with pytest.raises(CheckpointError, match=rf"stage 2 '{recipe.stages[1].name}' starts from the final checkpoint"
                                              rf" of stage 1 '{recipe.stages[0].name}', .*final.pt, which does not "
                                              r"exist; run that stage first \(filterkit train RECIPE --stage 1\)"):
        train(recipe, path, stage=2)
    assert not (tmp_path / "out" / "recipe.yaml").exists()  # a run that cannot start writes nothing


def test_weights_do_not_load_into_another_recipes_model(tiny_recipe, tmp_path):
    path = tiny_recipe(steps=1)
    recipe = load_recipe(path)
    result = train(recipe, path, stage=1)
    per_frame = load_recipe(tiny_recipe("per_frame.yaml", model={"pose_head": None, "predict": [],
                                                                  "fusion": {"name": "replace"}}, stages=[]))
    with pytest.raises(CheckpointError, match=r"does not fit this model; mismatching paper modules: "
                                              r".*ego_motion_decoder.*motion_encoder"):
        ckpt.load_weights(build_filter(per_frame.model), result["final_checkpoint"])
