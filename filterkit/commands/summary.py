"""``filterkit summary``: the parameters of each paper module of a recipe's model."""

from __future__ import annotations

import json
from pathlib import Path

from filterkit.outputs import plugin_prints_to_stderr
from filterkit.recipe import load_recipe


def run_summary(path: str | Path, as_json: bool = False, paper: str | None = None) -> int:
    """Builds the recipe's model without data and prints its parameter count per paper module, beside the paper's
    (``paper``: a key of ``PAPER_PARAMETERS``) when asked. With ``as_json`` what the plugins print while they are
    imported and built goes to stderr, so that stdout is the JSON alone."""
    from filterkit.filter.build import build_filter
    from filterkit.filter.summary import PAPER_PARAMETERS, format_parameters, module_parameters

    with plugin_prints_to_stderr(as_json):
        counts = module_parameters(build_filter(load_recipe(path).model))
    reference = PAPER_PARAMETERS[paper] if paper else None
    if as_json:
        print(json.dumps({"ours": counts, "paper": reference} if reference else counts))
    else:
        print(format_parameters(counts, reference))
    return 0
