"""The entry-point registry: lazy, never-crash discovery, conflicts, suggestions, the autoload switch."""

from __future__ import annotations

import json
import sys

import pytest

from filterkit.commands.plugins import run_plugins
from filterkit.errors import ComponentNotFound, PluginConflict, PluginLoadError
from filterkit.registry import Registry, build
from filterkit.recipe import load_recipe
from tests.conftest import TOY_RECIPE, write_distribution

COMPONENTS = """
from filterkit.registry import PluginArgs

class Widget:
    class Args(PluginArgs):
        depth: int = 2

    def __init__(self, args, **context):
        self.args, self.context = args, context

class NotAPlugin:
    pass
"""


@pytest.fixture
def acme(tmp_path, on_sys_path):
    """A third-party distribution 'acme-plugins' with a good, a broken and a contract-breaking backbone."""
    write_distribution(tmp_path, "acme-plugins", {
        "filterkit.backbones": {
            "widget": "acme_components:Widget",
            "resnet18x": "acme_components:Widget",
            "broken": "acme_missing_module:Thing",
            "noargs": "acme_components:NotAPlugin",
            "quits": "acme_quits:Thing",
        },
    }, {"acme_components": COMPONENTS, "acme_quits": "import sys\nsys.exit('acme_quits: no licence server')\n"})
    return on_sys_path(tmp_path)


def test_listing_imports_no_plugin(acme):
    registry = Registry()
    assert {"widget", "broken", "noargs", "resnet18x"} <= set(registry.names("backbones"))
    assert "acme_components" not in sys.modules
    entry = registry.entry("backbones", "widget")
    assert entry.distribution == "acme-plugins"
    assert entry.target == "acme_components:Widget"


def test_broken_plugin_is_reported_and_others_still_load(acme):
    registry = Registry()
    with pytest.raises(PluginLoadError, match=r"acme-plugins.*ModuleNotFoundError.*acme_missing_module"):
        registry.get("backbones", "broken")
    assert registry.get("backbones", "widget").__name__ == "Widget"
    assert "ModuleNotFoundError" in registry.load_error("backbones", "broken")
    assert registry.load_error("backbones", "widget") is None


def test_an_entry_point_that_names_no_class_says_what_it_should_name(tmp_path, on_sys_path):
    write_distribution(tmp_path, "half-plugins", {"filterkit.backbones": {"half": "acme_mod:"}})
    on_sys_path(tmp_path)
    with pytest.raises(PluginLoadError, match=r"cannot load plugin half = 'acme_mod:' \(distribution 'half-plugins', "
                                              r"group 'filterkit.backbones'\): its value 'acme_mod:' is not of the "
                                              r"form 'package.module:Class'$"):
        Registry().get("backbones", "half")


def test_a_plugin_that_exits_at_import_is_a_load_error_not_the_end(acme):
    with pytest.raises(PluginLoadError, match=r"acme-plugins.*SystemExit: acme_quits: no licence server"):
        Registry().get("backbones", "quits")


def test_what_a_plugin_prints_when_imported_goes_to_stderr_under_json(tmp_path, on_sys_path, capsys):
    write_distribution(tmp_path, "chatty-plugins", {"filterkit.backbones": {"chatty": "chatty_components:Widget"}},
                       {"chatty_components": "print('chatty: loaded')\n" + COMPONENTS})
    on_sys_path(tmp_path)
    run_plugins(as_json=True, registry=Registry())
    out, err = capsys.readouterr()
    assert json.loads(out)["groups"]["filterkit.backbones"] and "chatty: loaded\n" in err


def test_a_distribution_without_a_name_is_named_unknown(tmp_path, on_sys_path):
    write_distribution(tmp_path, "nameless", {"filterkit.backbones": {"nameless_widget": "acme_components:Widget"}})
    (tmp_path / "nameless-0.1.dist-info" / "METADATA").write_text("Metadata-Version: 2.1\nVersion: 0.1\n")
    on_sys_path(tmp_path)
    registry = Registry(autoload=False)
    assert registry.not_found("backbones", "nameless_widget").args[0].startswith("No 'filterkit.backbones' plugin")
    assert "'<unknown distribution>' registers it, but autoload=False" in str(
        registry.not_found("backbones", "nameless_widget"))


def test_a_recipe_imports_only_the_plugins_it_names(acme, toy_plugins, tmp_path, monkeypatch):
    for module in ("acme_components", "acme_quits"):  # imported by the tests before
        monkeypatch.delitem(sys.modules, module, raising=False)
    recipe = tmp_path / "recipe.yaml"
    recipe.write_text(TOY_RECIPE)
    registry = Registry()
    load_recipe(recipe, registry)  # names toy components only
    assert "acme_components" not in sys.modules and "acme_quits" not in sys.modules
    named = recipe.read_text().replace("name: toy_backbone\n    args:\n      depth: 10", "name: widget\n    args: {}")
    recipe.write_text(named)
    assert load_recipe(recipe, registry).model.backbone.args.depth == 2
    assert "acme_components" in sys.modules and "acme_quits" not in sys.modules


def test_a_misspelt_group_is_reported_with_the_group_meant(tmp_path, on_sys_path, capsys):
    write_distribution(tmp_path, "typo-plugins", {"filterkit.backbone": {"widget": "acme_components:Widget"}})
    on_sys_path(tmp_path)
    registry = Registry()
    [entry] = registry.unknown_groups()["filterkit.backbone"]
    assert (entry.name, entry.distribution) == ("widget", "typo-plugins") and "widget" not in registry.names("backbones")
    with pytest.raises(ComponentNotFound, match=r"plugin named 'widget' \('typo-plugins' registers it in the group "
                                                r"'filterkit.backbone', which filterkit does not have\)"):
        registry.get("backbones", "widget")
    assert run_plugins(registry=registry, load=False) == 1
    assert ("UNKNOWN GROUP: filterkit.backbone (did you mean filterkit.backbones?): widget (typo-plugins) will never "
            "be found") in capsys.readouterr().out


def test_plugin_without_args_model_is_a_load_error(acme):
    with pytest.raises(PluginLoadError, match="acme_components:NotAPlugin: the class NotAPlugin has no `Args` pydantic "
                                              "model"):
        Registry().get("backbones", "noargs")


def test_unknown_name_suggests_close_matches(acme):
    with pytest.raises(ComponentNotFound) as info:
        Registry().get("backbones", "widgit")
    message = str(info.value)
    assert "No 'filterkit.backbones' plugin named 'widgit'; did you mean 'widget'?" in message
    assert "Registered: " in message and "resnet18x" in message


def test_two_distributions_claiming_one_name_is_an_error_naming_both(acme, tmp_path, on_sys_path):
    other = tmp_path / "other"
    write_distribution(other, "bolt-plugins", {"filterkit.backbones": {"widget": "bolt_components:Widget"}},
                       {"bolt_components": COMPONENTS})
    on_sys_path(other)
    registry = Registry()
    with pytest.raises(PluginConflict) as info:
        registry.get("backbones", "widget")
    assert "'acme-plugins'" in str(info.value) and "'bolt-plugins'" in str(info.value)
    assert "rename the entry point in the package that reuses it" in str(info.value)
    assert len(registry.conflicts()) == 1
    assert registry.get("backbones", "resnet18x").__name__ == "Widget"  # the rest keeps working


def test_one_distribution_naming_a_plugin_twice_is_told_to_name_it_once(tmp_path, on_sys_path):
    root = write_distribution(tmp_path, "acme-plugins", {"filterkit.backbones": {"widget": "acme_a:Widget"}},
                              {"acme_a": COMPONENTS, "acme_b": COMPONENTS})
    points = root / "acme_plugins-0.1.dist-info" / "entry_points.txt"
    points.write_text(points.read_text() + "widget = acme_b:Widget\n")
    on_sys_path(root)
    with pytest.raises(PluginConflict, match=r"^the name 'widget' in group 'filterkit.backbones' is registered 2 "
                                             r"times by 'acme-plugins', as acme_a:Widget; acme_b:Widget: a package "
                                             r"names each of its plugins once in a group; .*"
                                             r"\[project.entry-points.\"filterkit.backbones\"\]"):
        Registry().get("backbones", "widget")


def test_disable_autoload_keeps_first_party_only(acme, monkeypatch):
    monkeypatch.setenv("FILTERKIT_DISABLE_PLUGIN_AUTOLOAD", "1")
    registry = Registry()
    assert not registry.autoload
    assert "widget" not in registry.names("backbones")
    assert all(e.distribution == "filterkit" for g in ("backbones", "fusions") for e in registry.entries(g))
    assert registry.not_found("backbones", "widget").describe("backbone").startswith(
        "unknown backbone 'widget' ('acme-plugins' registers it, but FILTERKIT_DISABLE_PLUGIN_AUTOLOAD=1 turns "
        "third-party plugins off)")


def test_unknown_group_is_reported():
    with pytest.raises(ComponentNotFound, match="did you mean 'backbones'"):
        Registry().names("backbone")


def test_build_validates_args_and_passes_context(acme, monkeypatch):
    import filterkit.registry as registry_module

    monkeypatch.setattr(registry_module, "_default", Registry())
    widget = build("backbones", "widget", {"depth": 5}, in_channels=3)
    assert widget.args.depth == 5 and widget.context == {"in_channels": 3}
    with pytest.raises(PluginLoadError, match=r"^plugin 'widget' of group 'filterkit.backbones': its arguments do not "
                                              r"validate: depth: Input should be a valid integer.*; shape: Extra "
                                              r"inputs are not permitted$"):
        build("backbones", "widget", {"depth": "deep", "shape": 2})  # as a plugin builds a component of its own
