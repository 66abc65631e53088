"""Recipes: YAML files validated by pydantic models built from the plugin registry."""

from filterkit.recipe.load import dump_recipe, load_recipe, resolve
from filterkit.recipe.schema import LOSS_TERMS, recipe_model

__all__ = ["LOSS_TERMS", "dump_recipe", "load_recipe", "recipe_model", "resolve"]
