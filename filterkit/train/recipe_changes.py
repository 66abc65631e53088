"""What a resumed run may change of the recipe its checkpoints were trained with.

A checkpoint stores the resolved recipe that wrote it. Resuming compares it with the recipe as it is now, field by
field: where the output goes, the device, the DataLoader's workers and the evaluation do not touch the weights, and a
stage not yet finished may change its own fields (a lower learning rate for its remaining steps, more steps). Every
other change, the seed, the model, the data, or a stage that has already trained, would make the weights those of
another recipe, so it is refused, each changed field at its line.
"""

from __future__ import annotations

from typing import Any

import yaml

from filterkit.errors import RecipeError, RecipeIssue

#: Fields of a recipe that leave the trained weights as they are.
FREE_FIELDS = ("output", "device", "eval", "data.num_workers")


def _leaves(value: Any, prefix: str, out: dict[str, Any]) -> dict[str, Any]:
    if isinstance(value, dict) and value:
        for key, item in value.items():
            _leaves(item, f"{prefix}.{key}" if prefix else str(key), out)
    else:
        out[prefix] = value
    return out


def _fields(recipe_yaml: str) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The recipe's fields outside the stages (dotted paths) and each stage's, by stage name."""
    data = yaml.safe_load(recipe_yaml)
    stages = {s["name"]: _leaves(s, "", {}) for s in data.pop("stages", [])}
    top = {k: v for k, v in _leaves(data, "", {}).items()
           if not any(k == f or k.startswith(f + ".") for f in FREE_FIELDS)}
    return top, stages


def _differences(old: dict[str, Any], new: dict[str, Any]) -> list[tuple[str, Any, Any]]:
    return [(k, old.get(k), new.get(k)) for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]


def check_recipe_changes(trained_yaml: str, recipe_yaml: str, stage_names: list[str], index: int, complete: bool,
                         path: str) -> list[str]:
    """Compares the recipe a stage's checkpoint was trained with to the recipe as it is now.

    Args:
        trained_yaml: the checkpoint's recipe.
        recipe_yaml: the recipe now.
        stage_names: the stages of the recipe now, in order.
        index: the stage the checkpoint belongs to.
        complete: whether the checkpoint ends the stage (a finished stage is passed over, not trained again).
        path: the checkpoint, for messages.

    Returns:
        The changed fields of the stage itself that the resumed stage takes from the recipe now (``stages.N.field:
        old -> new``); empty when nothing that matters changed.

    Raises:
        RecipeError: the seed, the model, the data, a stage before this one, or this one when it is finished, changed.
    """
    (old_top, old_stages), (new_top, new_stages) = _fields(trained_yaml), _fields(recipe_yaml)
    refused = _differences(old_top, new_top)
    allowed = []
    for i, name in enumerate(stage_names[: index + 1]):
        changes = [(f"stages.{i}.{k}", a, b) for k, a, b in _differences(old_stages.get(name, {}),
                                                                         new_stages.get(name, {}))]
        (allowed if i == index and not complete else refused).extend(changes)
    if refused:
        raise RecipeError([RecipeIssue(None, None, loc, f"is {new!r}, but {path} was trained with {old!r}: resume "
                                       "with the recipe it was trained with, or train in another output")
                           for loc, old, new in refused])
    return [f"{loc}: {old!r} -> {new!r}" for loc, old, new in allowed]
