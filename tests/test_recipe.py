"""Recipes: validation through plugin-declared models, located errors, extends."""

from __future__ import annotations

import textwrap

import pytest

from filterkit.errors import PluginLoadError, RecipeError
from filterkit.recipe import dump_recipe, load_recipe
from filterkit.registry import Registry
from tests.conftest import TOY_RECIPE as VALID

@pytest.fixture
def registry(toy_plugins):
    return Registry()


def write(tmp_path, name: str, text: str):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def issues_of(path, registry) -> list[str]:
    with pytest.raises(RecipeError) as info:
        load_recipe(path, registry)
    return [str(i) for i in info.value.issues]


def test_valid_recipe_validates_component_args_with_the_plugin_model(tmp_path, registry):
    recipe = load_recipe(write(tmp_path, "r.yaml", VALID), registry)
    assert recipe.model.backbone.args.depth == 10 and recipe.model.backbone.args.channels == 64
    assert type(recipe.model.backbone.args).__name__ == "Args"
    assert recipe.model.fusion.args.kind == "gate" and recipe.data.dataset.args.root == "/data"
    assert [s.name for s in recipe.stages] == ["first", "second"]
    assert recipe.stages[0].optimizer.name == "adam" and recipe.model.predict == []
    assert "depth: 10" in dump_recipe(recipe)


def test_unknown_component_names_field_value_line_and_choices(tmp_path, registry):
    path = write(tmp_path, "r.yaml", VALID.replace("name: toy_backbone", "name: resnet81"))
    [issue] = issues_of(path, registry)
    assert issue.startswith(f"{path}:4: model.backbone.name: unknown backbone 'resnet81'; did you mean 'resnet18'")
    assert "Registered: " in issue and "resnet18, " in issue and "toy_backbone" in issue


def test_typo_in_a_component_argument_is_located_in_its_args(tmp_path, registry):
    path = write(tmp_path, "r.yaml", VALID.replace("depth: 10", "dept: 10"))
    [issue] = issues_of(path, registry)
    assert issue == f"{path}:6: model.backbone.args.dept: extra inputs are not permitted"


def test_a_required_argument_left_out_with_all_args_is_named(tmp_path, registry):
    path = write(tmp_path, "r.yaml", VALID.replace("    args: {root: /data}\n", ""))
    [issue] = issues_of(path, registry)
    assert issue == f"{path}:10: data.dataset.args.root: field required"  # at the component


def test_every_error_is_reported_at_once_with_its_line(tmp_path, registry):
    text = VALID.replace("seed: 3", "seed: 3\nmodle: {}").replace("steps: 5", "steps: many")
    text = text.replace("{name: toy_fusion}", "{name: toy_fusion, args: {kind: product}}")
    issues = issues_of(write(tmp_path, "r.yaml", text), registry)
    assert len(issues) == 3
    assert any(":2: modle: extra inputs are not permitted" in i for i in issues)
    assert any(":9: model.fusion.args.kind: input should be 'gate' or 'sum' (got 'product')" in i for i in issues)
    assert any(":28: stages.1.steps: input should be a valid integer" in i for i in issues)


def test_yaml_syntax_error_has_a_line(tmp_path, registry):
    path = write(tmp_path, "r.yaml", "model:\n  backbone: {name: toy_backbone\n  seg_head: x\n")
    [issue] = issues_of(path, registry)
    assert issue.startswith(f"{path}:3: invalid YAML")


def test_a_key_given_twice_a_file_not_utf8_and_a_missing_parent_are_located(tmp_path, registry):
    path = write(tmp_path, "twice.yaml", "seed: 1\nstages:\n  - {name: a, steps: 1, steps: 2}\nseed: 2\n")
    [issue] = issues_of(path, registry)  # the first found; YAML itself would keep the last of each silently
    assert issue == f"{path}:3: stages.0.steps: is given twice in one mapping (first at line 3)"
    path = write(tmp_path, "twice2.yaml", "seed: 1\nseed: 2\n")
    assert issues_of(path, registry) == [f"{path}:2: seed: is given twice in one mapping (first at line 1)"]
    from filterkit.recipe.load import read_yaml  # a key that overrides a merged mapping's is no duplicate

    merged = write(tmp_path, "merged.yaml", "opt: &opt {name: adam, lr: 1.0e-4}\nstages:\n"
                                            "  - {name: a, optimizer: {<<: *opt, lr: 2.0e-4}}\n"
                                            "  - {<<: [{steps: 2}, {steps: 3}], name: b, steps: 4}\n")
    stages = read_yaml(merged)["stages"]
    assert stages[0]["optimizer"] == {"name": "adam", "lr": 2.0e-4} and stages[1] == {"steps": 4, "name": "b"}
    assert dict(read_yaml(write(tmp_path, "distinct.yaml", "m: {1: a, '1': b}\n"))["m"]) == {1: "a", "1": "b"}
    for text, line, field in [("m: {yes: a, true: b}\n", 1, "m.True"),  # one key as YAML reads them
                              ("m:\n  <<: {a: 1, a: 2}\n", 2, "m.a")]:  # within a merged mapping
        path = write(tmp_path, "same.yaml", text)
        with pytest.raises(RecipeError) as info:
            read_yaml(path)
        assert str(info.value.issues[0]).startswith(f"{path}:{line}: {field}: is given twice in one mapping")
    path = tmp_path / "latin1.yaml"
    path.write_bytes("seed: 1  # caf\u00e9\n".encode("latin-1"))
    [issue] = issues_of(path, registry)
    assert issue.startswith(f"{path}: not a recipe: byte 14 is not UTF-8 text")
    path = write(tmp_path, "child.yaml", "seed: 3\nextends: nothere.yaml\n")
    assert issues_of(path, registry) == [f"{path}:2: extends: 'nothere.yaml': no recipe file at "
                                         f"{tmp_path / 'nothere.yaml'} (relative to the folder of the recipe that "
                                         "extends it)"]


def test_broken_plugin_named_in_a_recipe_says_why(tmp_path, registry):
    path = write(tmp_path, "r.yaml", VALID.replace("name: toy_fusion", "name: broken_fusion"))
    [issue] = issues_of(path, registry)
    assert "model.fusion: cannot load plugin broken_fusion" in issue and "ModuleNotFoundError" in issue


def test_extends_overrides_merges_stages_by_name_and_skips(tmp_path, registry):
    write(tmp_path, "base.yaml", VALID)
    child = write(tmp_path, "child.yaml", """\
        extends: base.yaml
        model:
          backbone: {args: {channels: 32}}
        stages:
          - name: second
            skip: true
          - name: first
            steps: 99
          - name: third
            frames: [0, 1, 2, 3]
            losses: {temporal_consistency: 1.0}
            trainable: [feature_fusion]
            optimizer: {lr: 8.0e-5}
            batch_size: 1
            steps: 3
        """)
    recipe = load_recipe(child, registry)
    assert recipe.model.backbone.name == "toy_backbone"
    assert (recipe.model.backbone.args.depth, recipe.model.backbone.args.channels) == (10, 32)
    assert [(s.name, s.steps) for s in recipe.stages] == [("first", 99), ("third", 3)]


def test_errors_are_located_in_the_file_that_holds_the_value(tmp_path, registry):
    base = write(tmp_path, "base.yaml", VALID.replace("depth: 10", "depth: ten"))
    child = write(tmp_path, "child.yaml", "extends: base.yaml\nseed: x\n")
    issues = issues_of(child, registry)
    assert f"{base.resolve()}:6: model.backbone.args.depth: input should be a valid integer" in issues[1]
    assert f"{child.resolve()}:2: seed: input should be a valid integer" in issues[0]


def test_checks_across_fields_are_located_at_their_section_in_the_file_that_sets_it(tmp_path, registry):
    write(tmp_path, "base.yaml", VALID)
    child = write(tmp_path, "child.yaml", "extends: base.yaml\nmodel:\n  min_depth: 200.0\n")
    [issue] = issues_of(child, registry)
    assert issue == f"{child.resolve()}:2: model: max_depth (100.0) must be larger than min_depth (200.0)"
    twice = write(tmp_path, "twice.yaml", VALID.replace("name: second", "name: first"))
    [issue] = issues_of(twice, registry)
    assert issue == f"{twice.resolve()}:13: stages: stage names must be unique, got ['first', 'first']"


def test_a_recipe_that_is_not_a_mapping_says_so(tmp_path, registry):
    [issue] = issues_of(write(tmp_path, "list.yaml", "- model: {}\n"), registry)
    assert issue.endswith(":1: a recipe is a mapping of fields (model:, data:, stages:...), got a list")


def test_a_misspelt_stage_name_in_an_extending_recipe_is_answered_with_the_stage_meant(tmp_path, registry):
    write(tmp_path, "base.yaml", VALID)
    path = write(tmp_path, "child.yaml", """\
        extends: base.yaml
        stages:
          - name: secnd
            steps: 3
        """)
    [issue] = issues_of(path, registry)
    assert issue == (f"{path}:3: stages.0.name: no stage 'secnd' in the recipe this one extends; did you mean "
                     "'second'? (its stages: first, second; a new stage gives frames, losses, trainable, optimizer, "
                     "batch_size too)")
    full = VALID.split("stages:\n")[1].replace("name: second", "name: third")  # a new stage with all its fields
    assert [s.name for s in load_recipe(write(tmp_path, "more.yaml", f"extends: base.yaml\nstages:\n{full}"),
                                        registry).stages] == ["first", "second", "third"]


def test_extends_cycle_is_an_error(tmp_path, registry):
    write(tmp_path, "a.yaml", "extends: b.yaml\n")
    write(tmp_path, "b.yaml", "extends: a.yaml\n")
    [issue] = issues_of(tmp_path / "a.yaml", registry)
    assert "extend each other in a cycle" in issue


def test_extends_keeps_a_stage_fields_under_another_optimiser_and_refuses_to_skip_an_unknown_stage(tmp_path,
                                                                                                      registry):
    write(tmp_path, "base.yaml", VALID)
    child = write(tmp_path, "child.yaml", """\
        extends: base.yaml
        stages:
          - name: first
            optimizer: {name: adamw}
        """)
    [first, _] = load_recipe(child, registry).stages
    base_first = load_recipe(tmp_path / "base.yaml", registry).stages[0]
    assert (first.optimizer.name, first.optimizer.lr) == ("adamw", base_first.optimizer.lr)  # not a component
    typo = write(tmp_path, "typo.yaml", """\
        extends: base.yaml
        stages:
          - {name: secnd, skip: true}
        """)
    [issue] = issues_of(typo, registry)
    assert issue.startswith(f"{typo}:3: stages.0.name: skip: no stage 'secnd' in the recipe this one extends")
    assert "(its stages: first, second)" in issue


def test_flow_loss_options_need_the_residual_flow_term(tmp_path, registry):
    balanced = "losses: {residual_flow: 1.0}\n    flow_loss: {moving_threshold: 0.5}"
    recipe = load_recipe(write(tmp_path, "r.yaml", VALID.replace("losses: {residual_flow: 1.0}", balanced)), registry)
    assert recipe.stages[1].flow_loss.moving_threshold == 0.5 and recipe.stages[0].flow_loss.moving_threshold is None
    misplaced = "photometric: 2.0}\n    flow_loss: {moving_threshold: 0.5}"
    [issue] = issues_of(write(tmp_path, "r.yaml", VALID.replace("photometric: 2.0}", misplaced)), registry)
    assert "stages.0: " in issue and "flow_loss sets options of the residual_flow loss term" in issue


def test_photometric_loss_options_need_a_photometric_term(tmp_path, registry):
    matched = "photometric: 2.0}\n    photometric_loss: {match_gain: true}"
    recipe = load_recipe(write(tmp_path, "r.yaml", VALID.replace("photometric: 2.0}", matched)), registry)
    assert recipe.stages[0].photometric_loss.match_gain and not recipe.stages[1].photometric_loss.match_gain
    misplaced = "losses: {residual_flow: 1.0}\n    photometric_loss: {match_gain: true}"
    [issue] = issues_of(write(tmp_path, "r.yaml", VALID.replace("losses: {residual_flow: 1.0}", misplaced)), registry)
    assert "stages.1: " in issue and "photometric_loss sets options of the photometric and ego_photometric" in issue


def test_photometric_strides_include_full_resolution_and_need_the_photometric_term(tmp_path, registry):
    scales = "photometric: 2.0}\n    photometric_loss: {strides: [1, 2, 4, 8]}"
    recipe = load_recipe(write(tmp_path, "r.yaml", VALID.replace("photometric: 2.0}", scales)), registry)
    assert recipe.stages[0].photometric_loss.strides == [1, 2, 4, 8] and recipe.stages[1].photometric_loss.strides == [1]
    for strides in ("[2, 4]", "[1, 3]", "[1, 1]"):
        bad = f"photometric: 2.0}}\n    photometric_loss: {{strides: {strides}}}"
        [issue] = issues_of(write(tmp_path, "r.yaml", VALID.replace("photometric: 2.0}", bad)), registry)
        assert "stages.0.photometric_loss.strides" in issue and "distinct powers of two that include 1" in issue
    misplaced = "losses: {residual_flow: 1.0}\n    photometric_loss: {strides: [1, 2]}"
    [issue] = issues_of(write(tmp_path, "r.yaml", VALID.replace("losses: {residual_flow: 1.0}", misplaced)), registry)
    assert "stages.1: " in issue and "photometric_loss.strides sets the scales of the photometric loss term" in issue


def test_a_plugin_validator_that_raises_a_defect_is_named_with_its_place(tmp_path, toy_plugins, on_sys_path):
    from tests.conftest import write_distribution

    write_distribution(tmp_path / "dist", "picky-plugins", {"filterkit.backbones": {"picky": "picky_components:Picky"}},
                       {"picky_components": """
                           from pydantic import field_validator

                           from filterkit.registry import PluginArgs

                           class Picky:
                               class Args(PluginArgs):
                                   depth: int = 2

                                   @field_validator("depth")
                                   @classmethod
                                   def known(cls, depth):
                                       return {1: 1, 2: 2}[depth]  # a KeyError for 3: a defect, not a ValueError
                       """})
    on_sys_path(tmp_path / "dist")
    path = write(tmp_path, "r.yaml", VALID.replace("name: toy_backbone\n    args:\n      depth: 10",
                                                   "name: picky\n    args:\n      depth: 3"))
    with pytest.raises(PluginLoadError, match=rf"^{path}: validating the recipe raised KeyError: 3, in "
                                              r".*picky_components.py:\d+ \(known\); a plugin's validator says a "
                                              r"wrong argument with a ValueError$"):
        load_recipe(path, Registry())
