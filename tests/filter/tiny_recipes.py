"""Tiny variants of the shipped recipes: the same components, a few thousand parameters each, for fast tests.

A test writes ``extends: <recipe>`` plus narrow ``args`` for each component the recipe uses, so every recipe is
exercised through the real loader and builder without its real size (no weights are downloaded).
"""

from __future__ import annotations

from pathlib import Path

import yaml

from filterkit.recipe import load_recipe, resolve

REPO = Path(__file__).resolve().parents[2]
RECIPES = sorted((REPO / "recipes").rglob("*.yaml"))

#: (recipe key, component name) -> tiny arguments.
TINY_ARGS = {
    ("backbone", "deeplabv3plus"): {"model": "resnet10t", "out_index": 2, "aspp_channels": 16,
                                    "atrous_rates": [1, 2, 3]},
    ("backbone", "hrnetv2"): {"model": "hrnet_w18_small"},
    ("seg_head", "deeplabv3plus"): {"low_level_channels": 8, "channels": 16},
    ("depth_head", "mcds_vss"): {"channels": [16, 16, 8, 8, 8]},
    ("pose_head", "mcds_vss"): {"motion_channels": [16, 16, 8], "camera_channels": 8,
                                "decoder_channels": [8, 8, 8, 8]},
    ("pose_head", "pixels"): {"channels": [8, 8, 8, 8, 8], "camera_channels": 8},
    ("flow_head", "lite_raft"): {"feature_channels": 8, "hidden_channels": 8, "context_channels": 8,
                                 "corr_levels": 2, "iterations": 2},
    ("flow_head", "pixels"): {"encoder_channels": [4, 4, 8, 8], "feature_channels": 8, "hidden_channels": 8,
                              "context_channels": 8, "corr_levels": 2, "iterations": 2},
}


def tiny_recipe(path: Path, tmp_path: Path):
    """``path``'s recipe with every component narrowed (validated, not built)."""
    model = resolve(path)["model"]
    overrides = {key: {"args": TINY_ARGS[(key, model[key]["name"])]}
                 for key in ("backbone", "seg_head", "depth_head", "pose_head", "flow_head")
                 if model.get(key) and (key, model[key]["name"]) in TINY_ARGS}
    tiny = tmp_path / f"tiny_{path.stem}.yaml"
    tiny.write_text(yaml.safe_dump({"extends": str(path), "model": overrides}))
    return load_recipe(tiny)
