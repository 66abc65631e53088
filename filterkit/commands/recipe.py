"""``filterkit recipe check|show``."""

from __future__ import annotations

from pathlib import Path

from filterkit.errors import FilterkitError
from filterkit.recipe import dump_recipe, load_recipe


def summarize(recipe) -> str:
    """One line that says what a valid recipe builds and trains."""
    m = recipe.model
    predict = ", ".join(p.name for p in m.predict) or "none (per-frame)"
    stages = ", ".join(s.name for s in recipe.stages) or "none"
    return (f"backbone {m.backbone.name}, predict [{predict}], fusion {m.fusion.name}; "
            f"dataset {recipe.data.dataset.name}; {len(recipe.stages)} stage(s): {stages}")


def check(path: str | Path) -> int:
    """Validates a recipe, builds its filter (a plugin that cannot be built with the recipe's arguments is an error
    too) and prints a one-line summary; errors raise RecipeError or FilterkitError, exit 2."""
    from filterkit.filter.build import build_filter  # torch and the plugins: only once the recipe validates

    recipe = load_recipe(path)
    try:
        build_filter(recipe.model)
    except FilterkitError as exc:
        raise FilterkitError(f"{path}: {exc}") from exc
    print(f"{path}: valid: {summarize(recipe)}")
    return 0


def show(path: str | Path) -> int:
    """Prints the resolved recipe as YAML."""
    print(dump_recipe(load_recipe(path)), end="")
    return 0
