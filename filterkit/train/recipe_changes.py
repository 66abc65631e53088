"""What a resumed run may change of the recipe its checkpoints were trained with.

A checkpoint stores the resolved recipe that wrote it. Resuming compares it with the recipe as it is now, field by
field: where the output goes, the device, the DataLoader's workers, the validation split, the evaluation and a stage's
``goal`` do not touch the weights, and a stage not yet finished may change its own fields (a lower learning rate for
its remaining steps, more steps) but what its optimiser's state is made of (``trainable``, ``optimizer.name``). Every
other change, the seed, the model, the data, the stages that have trained and their order, would make the weights
those of another recipe, so it is refused, each changed field at its line. A path is a value like any other: a
dataset or weights file moved elsewhere is a change (give the recipe the old path, e.g. through a symbolic link).
"""

from __future__ import annotations

from typing import Any

from pathlib import Path

import yaml

from filterkit.errors import RecipeError, RecipeIssue
from filterkit.recipe.load import dump_recipe, validate_recipe

#: Fields of a recipe that leave the trained weights as they are.
FREE_FIELDS = ("output", "device", "eval", "data.num_workers", "data.val_split")
#: Fields of a stage that say what it is for, not what it trains.
FREE_STAGE_FIELDS = ("goal",)
#: Fields of the stage being resumed that its optimiser's state depends on.
OPTIMISER_FIELDS = ("trainable", "optimizer.name")


def _leaves(value: Any, prefix: str, out: dict[str, Any]) -> dict[str, Any]:
    if isinstance(value, dict) and value:
        for key, item in value.items():
            _leaves(item, f"{prefix}.{key}" if prefix else str(key), out)
    else:
        out[prefix] = value
    return out


def _within(field: str, prefixes: tuple[str, ...]) -> bool:
    return any(field == p or field.startswith(p + ".") for p in prefixes)


def _fields(recipe_yaml: str) -> tuple[dict[str, Any], list[str], dict[str, dict[str, Any]]]:
    """The recipe's fields outside the stages (dotted paths), its stage names in order, and each stage's fields."""
    data = yaml.safe_load(recipe_yaml)
    stages = data.pop("stages", [])
    fields = {s["name"]: {k: v for k, v in _leaves(s, "", {}).items() if not _within(k, FREE_STAGE_FIELDS)}
              for s in stages}
    top = {k: v for k, v in _leaves(data, "", {}).items() if not _within(k, FREE_FIELDS)}
    return top, [s["name"] for s in stages], fields


def _as_now(recipe_yaml: str, path: str) -> str:
    """A checkpoint's recipe as the schema now writes it, with the defaults of fields added since it was written
    (as it was, where it no longer validates)."""
    try:
        return dump_recipe(validate_recipe(yaml.safe_load(recipe_yaml), Path(path)))
    except RecipeError:
        return recipe_yaml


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
        RecipeError: the seed, the model, the data, the stages up to this one or their order, this one when it is
            finished, or what its optimiser's state is made of changed.
    """
    old_top, old_names, old_stages = _fields(_as_now(trained_yaml, path))
    new_top, _, new_stages = _fields(recipe_yaml)
    name, trained = stage_names[index], stage_names[: index + 1]
    if name not in old_names or old_names[: old_names.index(name) + 1] != trained:
        before = old_names[: old_names.index(name) + 1] if name in old_names else old_names
        raise RecipeError([RecipeIssue(None, None, "stages", f"the stages up to {name!r} are {trained}, but {path} "
                                       f"was trained after {before}: resume with the recipe it was trained with, or "
                                       "train in another output")])
    refused = _differences(old_top, new_top)
    allowed = []
    for i, stage in enumerate(trained):
        for field, old, new in _differences(old_stages[stage], new_stages[stage]):
            resumed = i == index and not complete and not _within(field, OPTIMISER_FIELDS)
            (allowed if resumed else refused).append((f"stages.{i}.{field}", old, new))
    if refused:
        raise RecipeError([RecipeIssue(None, None, loc, f"is {new!r}, but {path} was trained with {old!r}: resume "
                                       "with the recipe it was trained with, or train in another output")
                           for loc, old, new in refused])
    return [f"{loc}: {old!r} -> {new!r}" for loc, old, new in allowed]
