"""Tiny recipes on tiny synthetic data, and checkpoints of their randomly initialised filters, for the tests of
``filterkit eval``, ``filterkit infer`` and ``filterkit.load``."""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

import pytest
import torch
import yaml

from filterkit.filter.build import build_filter
from filterkit.recipe import dump_recipe, load_recipe
from filterkit.train import checkpoint as ckpt

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "recipes" / "synthetic" / "tiny.yaml"

#: Two validation sequences of four 64x128 frames (and two training sequences for the layout prior).
TINY_DATA = {"dataset": {"name": "synthetic", "args": {
    "size": [64, 128], "frames_per_sequence": 4, "sequences": {"train": 2, "val": 2, "test": 0}}}}

#: The per-frame variant: no predict step, no memory.
PER_FRAME = {"flow_head": None, "predict": [], "fusion": {"name": "replace"}}


@contextmanager
def one_thread():
    """One intra-op thread: the tiny models are fastest so, and the machine's cores are shared with other runs."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def write_recipe(folder: Path, name: str = "tiny", model: dict | None = None, **sections) -> Path:
    """A recipe extending ``recipes/synthetic/tiny.yaml`` with the tiny data, evaluation over whole sequences."""
    if not TINY.exists():
        pytest.skip("recipes/synthetic/tiny.yaml is not there yet")
    data = {"extends": str(TINY), "data": TINY_DATA, "eval": {"frames": [0, 1, 2, 3], "panels": 1},
            "output": {"dir": str(folder / name)}, **sections}
    if model:
        data["model"] = model
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def save_checkpoint(recipe_path: Path, path: Path, seed: int = 0) -> Path:
    """Builds the recipe's filter with random weights (seeded) and saves it as ``filterkit train`` would."""
    recipe = load_recipe(recipe_path)
    torch.manual_seed(seed)
    model = build_filter(recipe.model)
    text = dump_recipe(recipe)
    payload = {"format": ckpt.FORMAT, "stage": "random", "stage_index": 0, "step": 0, "steps": 0, "complete": True,
               "model": model.state_dict(), "module_prefixes": ckpt.module_prefixes(model), "recipe": text,
               "recipe_hash": ckpt.recipe_hash(text)}
    return ckpt.save_atomic(payload, path)
