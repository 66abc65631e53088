"""Shared fixtures: fake plugin distributions on sys.path (npe2's trick) and a recipe of toy components."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest


REPO = Path(__file__).resolve().parents[1]


def write_distribution(root: Path, name: str, entry_points: dict[str, dict[str, str]],
                       modules: dict[str, str] | None = None) -> Path:
    """Writes ``<name>-0.1.dist-info`` with ``entry_points.txt`` (and module files) below ``root``."""
    info = root / f"{name.replace('-', '_')}-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    lines = []
    for group, eps in entry_points.items():
        lines.append(f"[{group}]")
        lines += [f"{k} = {v}" for k, v in eps.items()]
    (info / "entry_points.txt").write_text("\n".join(lines) + "\n")
    for module, source in (modules or {}).items():
        (root / f"{module}.py").write_text(textwrap.dedent(source))
    return root


TOY_COMPONENTS = """
from typing import Literal

from torch import nn

from filterkit.filter.fuse import Fusion as FusionInterface
from filterkit.filter.interfaces import FeatureInfo, ImageEncoder, SegmentationHead
from filterkit.registry import PluginArgs

class Component:
    def __init__(self, args, **context):
        self.args = args

class Built(nn.Module):  # a filter part that is built (recipe check builds the filter) but never run
    def __init__(self, args, **context):
        super().__init__()
        self.args = args

    def forward(self, *inputs):
        raise NotImplementedError

class Backbone(Built, ImageEncoder):
    class Args(PluginArgs):
        depth: int = 18
        channels: int = 64

    def __init__(self, args, **context):
        super().__init__(args)
        self.feature_info = FeatureInfo(channels=args.channels, stride=8)

class Head(Built, SegmentationHead):
    class Args(PluginArgs):
        dropout: float = 0.0

class Fusion(Built, FusionInterface):
    class Args(PluginArgs):
        kind: Literal["gate", "sum"] = "gate"

class Dataset(Component):
    class Args(PluginArgs):
        root: str
"""

TOY_RECIPE = """\
seed: 3
model:
  backbone:
    name: toy_backbone
    args:
      depth: 10
  seg_head: {name: toy_head}
  fusion: {name: toy_fusion}
data:
  dataset:
    name: toy_dataset
    args: {root: /data}
stages:
  - name: first
    frames: [-1, 0, 1]
    losses: {segmentation: 1.0, photometric: 2.0}
    trainable: [image_encoder, segmentation_decoder]
    optimizer: {lr: 2.0e-4}
    batch_size: 4
    steps: 10
  - name: second
    frames: [0, 1]
    losses: {residual_flow: 1.0}
    trainable: [residual_flow_decoder]
    optimizer: {lr: 1.0e-4}
    batch_size: 2
    steps: 5
"""


@pytest.fixture
def on_sys_path(monkeypatch):
    """Puts a folder on sys.path for one test."""

    def add(path: Path) -> Path:
        monkeypatch.syspath_prepend(str(path))
        return path

    return add




@pytest.fixture
def toy_plugins(tmp_path, on_sys_path) -> Path:
    """A distribution 'toy-plugins' of pure-Python components (no torch), on sys.path; returns its folder."""
    root = write_distribution(tmp_path / "toy_dist", "toy-plugins", {
        "filterkit.backbones": {"toy_backbone": "toy_components:Backbone", "resnet18": "toy_components:Backbone"},
        "filterkit.seg_heads": {"toy_head": "toy_components:Head"},
        "filterkit.fusions": {"toy_fusion": "toy_components:Fusion", "broken_fusion": "toy_nowhere:Fusion",
                              "misfiled_head": "toy_components:Head"},  # a segmentation head in the wrong group
        "filterkit.datasets": {"toy_dataset": "toy_components:Dataset"},
    }, {"toy_components": TOY_COMPONENTS})
    return on_sys_path(root)
