"""A third-party plugin package, pip-installed into a temporary folder, works without touching filterkit."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.conftest import REPO

SAMPLE = REPO / "tests" / "sample_plugin"

USE_IN_A_FILTER = """
import torch
from filterkit.filter.build import build_filter
from filterkit.recipe import load_recipe

recipe = load_recipe({recipe!r})
model = build_filter(recipe.model).eval()
images, K = torch.rand(1, 3, 3, 64, 128), torch.tensor([[[60.0, 0, 64], [0, 60.0, 32], [0, 0, 1]]])
with torch.no_grad():
    outputs = model(images, K)
print(type(model.image_encoder).__module__, len(outputs), tuple(outputs[-1].logits.shape),
      tuple(outputs[-1].ego_warped.shape))
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """``pip install --no-build-isolation --no-deps --target TMP`` of the sample plugin; the venv is left as it was."""
    tmp = tmp_path_factory.mktemp("oot")
    source = shutil.copytree(SAMPLE, tmp / "src")  # the build writes into its source folder: keep tests/ clean
    target = tmp / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-build-isolation", "--no-deps",
                    "--no-index", "--target", str(target), str(source)], check=True, capture_output=True, timeout=300)
    return target


def run(target: Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(target))
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env, timeout=300, cwd=REPO)


def test_the_environment_is_left_as_it_was(installed):
    result = subprocess.run([sys.executable, "-c", "import filterkit_sample_plugin"], capture_output=True)
    assert result.returncode != 0


def test_plugins_lists_it_with_its_distribution(installed):
    table = json.loads(run(installed, "-m", "filterkit", "plugins", "--json").stdout)
    rows = {r["name"]: r for r in table["groups"]["filterkit.backbones"]}
    assert rows["sample_convnet"]["distribution"] == "filterkit-sample-plugin"
    assert rows["sample_convnet"]["status"] == "ok"
    assert rows["deeplabv3plus"]["distribution"] == "filterkit"


def test_autoload_switch_hides_it(installed):
    env = dict(os.environ, PYTHONPATH=str(installed), FILTERKIT_DISABLE_PLUGIN_AUTOLOAD="1")
    out = subprocess.run([sys.executable, "-m", "filterkit", "plugins", "--json", "--no-import"],
                         capture_output=True, text=True, env=env, timeout=120).stdout
    names = [r["name"] for r in json.loads(out)["groups"]["filterkit.backbones"]]
    assert "sample_convnet" not in names and "deeplabv3plus" in names


def test_a_recipe_uses_it_in_the_filter(installed, tmp_path):
    recipe = tmp_path / "third_party.yaml"
    recipe.write_text(textwrap.dedent(f"""\
        extends: {REPO / 'recipes' / 'synthetic' / 'tiny.yaml'}
        model:
          backbone: {{name: sample_convnet, args: {{width: 4}}}}
        """))
    check = run(installed, "-m", "filterkit", "recipe", "check", str(recipe))
    assert check.returncode == 0, check.stderr
    assert "backbone sample_convnet" in check.stdout
    typo = recipe.read_text().replace("width: 4", "widht: 4")
    recipe.write_text(typo)
    bad = run(installed, "-m", "filterkit", "recipe", "check", str(recipe))
    assert bad.returncode == 2 and ":3: model.backbone.args.widht: extra inputs are not permitted" in bad.stderr
    recipe.write_text(typo.replace("widht", "width"))
    used = run(installed, "-c", USE_IN_A_FILTER.format(recipe=str(recipe)))
    assert used.returncode == 0, used.stderr
    assert used.stdout.split() == ["filterkit_sample_plugin.convnet", "3", "(1,", "19,", "64,", "128)",
                                   "(1,", "16,", "8,", "16)"]
