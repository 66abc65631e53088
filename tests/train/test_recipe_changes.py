"""What a resumed run may change of the recipe its checkpoints were trained with."""

from __future__ import annotations

import pytest
import yaml

from filterkit.errors import RecipeError
from filterkit.recipe.load import dump_recipe, load_recipe
from filterkit.train.recipe_changes import check_recipe_changes
from tests.conftest import REPO

TRAINED = {
    "seed": 0, "device": "auto",
    "model": {"num_classes": 19, "flow_head": {"name": "pixels", "args": {"iterations": 1}}},
    "data": {"dataset": {"name": "synthetic", "args": {"size": [64, 128]}}, "num_workers": 0},
    "stages": [{"name": "geometry", "steps": 6, "optimizer": {"lr": 5e-4}},
               {"name": "residual_flow", "steps": 4, "optimizer": {"lr": 1e-4}}],
    "eval": {"panels": 4}, "output": {"dir": "runs/a", "log_every": 10},
}
NAMES = ["geometry", "residual_flow"]


def changed(**edits) -> str:
    """The trained recipe with dotted-path ``edits`` (``stages.1.optimizer.lr``), as YAML."""
    data = yaml.safe_load(yaml.safe_dump(TRAINED))
    for path, value in edits.items():
        *parents, last = path.split("__")
        node = data
        for key in parents:
            node = node[int(key)] if key.isdigit() else node[key]
        node[last] = value
    return yaml.safe_dump(data)


def check(now: str, index: int = 1, complete: bool = False) -> list[str]:
    return check_recipe_changes(yaml.safe_dump(TRAINED), now, NAMES, index, complete, "step_2.pt")


def test_what_leaves_the_weights_as_they_are_is_no_change():
    assert check(changed(output__dir="runs/moved", device="cpu", data__num_workers=8, eval__panels=0)) == []


def test_the_stage_being_resumed_takes_its_own_new_fields():
    notes = check(changed(stages__1__optimizer__lr=5e-5, stages__1__steps=8))
    assert notes == ["stages.1.optimizer.lr: 0.0001 -> 5e-05", "stages.1.steps: 4 -> 8"]


@pytest.mark.parametrize("edits, loc, old, new", [
    ({"seed": 1}, "seed", 0, 1),
    ({"model__flow_head__args__iterations": 3}, "model.flow_head.args.iterations", 1, 3),
    ({"data__dataset__args__size": [96, 192]}, "data.dataset.args.size", [64, 128], [96, 192]),
    ({"stages__0__steps": 10}, "stages.0.steps", 6, 10),  # a stage that has already trained
])
def test_a_change_the_trained_weights_do_not_allow_is_refused_at_its_field(edits, loc, old, new):
    with pytest.raises(RecipeError) as err:
        check(changed(**edits))
    [issue] = err.value.issues
    assert issue.loc == loc
    assert issue.message == (f"is {new!r}, but step_2.pt was trained with {old!r}: resume with the recipe it was "
                             "trained with, or train in another output")


def test_a_finished_stage_passed_over_may_not_change_either():
    with pytest.raises(RecipeError, match=r"stages.1.optimizer.lr: is 5e-05, but step_2.pt was trained with 0.0001"):
        check(changed(stages__1__optimizer__lr=5e-5), complete=True)
    assert check(changed(stages__1__optimizer__lr=5e-5), index=0, complete=True) == []  # a later stage's change


def test_the_stages_that_trained_and_their_order_may_not_change():
    dropped = yaml.safe_load(yaml.safe_dump(TRAINED))
    dropped["stages"] = dropped["stages"][1:]  # geometry left out: the weights went through it all the same
    with pytest.raises(RecipeError, match=r"stages: the stages up to 'residual_flow' are \['residual_flow'\], but "
                                          r"step_2.pt was trained after \['geometry', 'residual_flow'\]"):
        check_recipe_changes(yaml.safe_dump(TRAINED), yaml.safe_dump(dropped), ["residual_flow"], 0, False,
                             "step_2.pt")
    inserted = yaml.safe_load(yaml.safe_dump(TRAINED))
    inserted["stages"].insert(1, {"name": "extra", "steps": 1})
    with pytest.raises(RecipeError) as err:
        check_recipe_changes(yaml.safe_dump(TRAINED), yaml.safe_dump(inserted), ["geometry", "extra", "residual_flow"],
                             2, False, "step_2.pt")
    assert [i.loc for i in err.value.issues] == ["stages"]  # one issue, not one per field


def test_what_the_resumed_stages_optimiser_state_is_made_of_may_not_change():
    with pytest.raises(RecipeError, match=r"stages.1.trainable: is \['a', 'b'\]"):
        check(changed(stages__1__trainable=["a", "b"]))
    with pytest.raises(RecipeError, match=r"stages.1.optimizer.name: is 'sgd'"):
        check(changed(stages__1__optimizer={"lr": 1e-4, "name": "sgd"}))


def test_a_stages_goal_is_no_change():
    assert check(changed(stages__0__goal="depth first"), index=1, complete=True) == []


def test_a_checkpoint_of_an_older_schema_compares_with_its_fields_defaults():
    """A field added to the schema since the checkpoint was written is no change where it holds its default."""
    now = dump_recipe(load_recipe(REPO / "recipes" / "synthetic" / "mcds_vss.yaml"))
    older = yaml.safe_load(now)
    for stage in older["stages"]:
        del stage["grad_clip"]  # as a recipe written before the field existed
    names = [s["name"] for s in older["stages"]]
    assert check_recipe_changes(yaml.safe_dump(older), now, names, 1, False, "step_2.pt") == []
    older["stages"][0]["grad_clip"] = 1.0  # but a value other than the default is one
    with pytest.raises(RecipeError, match=r"stages.0.grad_clip: is None, but step_2.pt was trained with 1.0"):
        check_recipe_changes(yaml.safe_dump(older), now, names, 1, False, "step_2.pt")
