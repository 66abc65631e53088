"""``filterkit summary``: the parameters of each paper module of a recipe's model."""

from __future__ import annotations

import json
from pathlib import Path

from filterkit.recipe import load_recipe


def run_summary(path: str | Path, as_json: bool = False) -> int:
    """Builds the recipe's model without data and prints its parameter count per paper module."""
    from filterkit.filter.build import build_filter
    from filterkit.filter.summary import format_parameters, module_parameters

    counts = module_parameters(build_filter(load_recipe(path).model))
    print(json.dumps(counts) if as_json else format_parameters(counts))
    return 0
