"""Shared fixtures: fake plugin distributions on sys.path (npe2's trick) and the tiny recipe."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import pytest

from filterkit.registry import Registry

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


@pytest.fixture
def on_sys_path(monkeypatch):
    """Puts a folder on sys.path for one test."""

    def add(path: Path) -> Path:
        monkeypatch.syspath_prepend(str(path))
        return path

    return add


@pytest.fixture
def fresh_registry():
    """A registry that discovers entry points anew (after a test changed sys.path)."""
    return lambda **kw: Registry(**kw)
