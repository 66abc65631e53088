"""Fixtures of the training tests: a two-module stand-in for a filter, and tiny recipes on the synthetic data."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import torch
import yaml
from torch import nn

REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "recipes" / "synthetic" / "tiny.yaml"


class TwoModuleFilter(nn.Module):
    """Has ``paper_modules()`` like a filter: an encoder (with BatchNorm) and a segmentation decoder."""

    def __init__(self, width: int = 4):
        super().__init__()
        self.encoder = nn.Sequential(nn.Conv2d(3, width, 3), nn.BatchNorm2d(width))
        self.decoder = nn.Conv2d(width, 2, 1)

    def paper_modules(self) -> dict[str, nn.Module]:
        return {"image_encoder": self.encoder, "segmentation_decoder": self.decoder}


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny tensors train fastest on one thread, and a machine shared with other processes does not make the
    threads wait for each other; the subprocesses of the tests get ``OMP_NUM_THREADS=1`` alike."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def two_module_filter() -> type[TwoModuleFilter]:
    return TwoModuleFilter


@contextmanager
def folder_held_elsewhere(folder: Path) -> Iterator[subprocess.Popen]:
    """Another process holding ``folder``'s writer lock (``filterkit.outputs.hold_folder``) until it is killed, as
    the context ends."""
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from pathlib import Path; "
                               "from filterkit.outputs import hold_folder; lock = hold_folder(Path(sys.argv[1])); "
                               "print('held', flush=True); time.sleep(600)", str(folder)],
                              env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "held\n"
        yield holder
    finally:
        holder.kill()
        holder.wait()


@pytest.fixture
def tiny_recipe(tmp_path):
    """Writes a recipe that extends ``recipes/synthetic/tiny.yaml`` with overrides; returns its path.

    ``steps`` and ``checkpoint_every`` apply to every stage; ``stages`` merges per stage name.
    """
    if not TINY.exists():
        pytest.skip("recipes/synthetic/tiny.yaml is not there yet")

    def write(name: str = "recipe.yaml", *, steps: int = 2, out_dir: Path | None = None, **overrides) -> Path:
        base = yaml.safe_load(TINY.read_text())
        stages = [{"name": s["name"], "steps": steps} for s in base.get("stages", [])]
        data = {"extends": str(TINY), "stages": stages,
                "output": {"dir": str(out_dir or tmp_path / "out"), "log_every": 1, "checkpoint_every": 1000}}
        for key, value in overrides.items():
            if key == "stages":
                by_name = {s["name"]: s for s in data["stages"]}
                for stage in value:
                    by_name.setdefault(stage["name"], {"name": stage["name"]}).update(stage)
                data["stages"] = list(by_name.values())
            elif isinstance(value, dict) and isinstance(data.get(key), dict):
                data[key] = {**data[key], **value}
            else:
                data[key] = value
        path = tmp_path / name
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        return path

    return write


def owner_of(prefixes: dict[str, str], key: str) -> str | None:
    """The paper module a state-dict key belongs to."""
    matches = [(len(p), m) for m, p in prefixes.items() if key.startswith(p + ".")]
    return max(matches)[1] if matches else None


@pytest.fixture
def module_of():
    return owner_of


@pytest.fixture
def make_run():
    """A single-process :class:`~filterkit.train.run.Run` of a recipe, to call ``run_stage`` directly."""
    from filterkit.recipe.load import dump_recipe
    from filterkit.train import checkpoint
    from filterkit.train.distributed import Distributed
    from filterkit.train.run import Run

    def make(recipe) -> Run:
        text = dump_recipe(recipe)
        return Run(recipe, text, checkpoint.recipe_hash(text), recipe.output.dir, Distributed())

    return make
