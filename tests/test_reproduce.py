"""The main job's pipeline at a tiny size: every stage runs, and the table, JSON, panels and curves are written.

Accuracy is not asserted here: it is measured by the main job itself (docs/results.md).
"""

from __future__ import annotations

import json
import platform
import subprocess
import sys
import zipfile
from importlib.metadata import version

import pytest
import torch

from filterkit.environment import PACKAGES, cpu_name
from filterkit.errors import RecipeError
from filterkit.eval.report import SUMMARY_COLUMNS
from filterkit.reproduce import RECIPES, reproduce, stage1_warnings
from tests.conftest import REPO

TINY = REPO / "recipes" / "synthetic" / "tiny.yaml"
PER_FRAME = """\
model:
  flow_head: null
  predict: []
  fusion: {name: replace}
stages:
  - {name: residual_flow, skip: true}
  - {name: ego_filter, skip: true}
  - {name: temporal, skip: true}
"""


def test_the_main_job_runs_every_stage_and_writes_its_outputs(tmp_path):
    recipes = tmp_path / "recipes"
    recipes.mkdir()
    (recipes / "mcds_vss.yaml").write_text(f"extends: {TINY}\n")
    (recipes / "per_frame.yaml").write_text(f"extends: {TINY}\n{PER_FRAME}")
    out = tmp_path / "out"
    summary = reproduce(out, recipes=recipes, log=lambda _: None)

    results = json.loads((out / "results.json").read_text())
    assert results == json.loads(json.dumps(summary))
    assert list(results["models"]) == ["per-frame", "MCDS-VSS"]
    for model in results["models"].values():
        assert set(SUMMARY_COLUMNS) <= set(model)
    assert list(results["models"]["MCDS-VSS"]["stage_wall_time_s"]) == ["geometry", "residual_flow", "ego_filter",
                                                                        "temporal"]
    assert results["models"]["per-frame"]["residual EPE (moving)"] is None  # no residual flow without a filter
    assert 0.0 <= results["models"]["MCDS-VSS"]["TC"] <= 1.0
    table = (out / "results.md").read_text()
    assert ("| model | mIoU (%) | TC (%) | shared-class TC (%) | depth abs-rel | delta<1.25 | pose t-err | pose r-err "
            "| residual EPE (moving) |") in table
    assert "| per-frame |" in table and "| MCDS-VSS |" in table
    assert results["warnings"] == stage1_warnings(json.loads((out / "eval" / "results.json").read_text()))
    assert table.count("**Warning:**") == len(results["warnings"])
    assert (out / "loss_curves.png").stat().st_size > 10_000
    assert list((out / "eval" / "panels").glob("*_MCDS-VSS_vs_per-frame.png"))

    again = reproduce(out, recipes=recipes, log=lambda _: None)  # a finished run is passed over, not retrained
    assert again["models"]["MCDS-VSS"]["TC"] == summary["models"]["MCDS-VSS"]["TC"]
    recorded = {s: json.loads((out / "mcds_vss" / s / "summary.json").read_text())["wall_s"]
                for s in ("geometry", "residual_flow", "ego_filter", "temporal")}
    assert again["models"]["MCDS-VSS"]["stage_wall_time_s"] == {s: round(t, 1) for s, t in recorded.items()}
    assert again["models"]["MCDS-VSS"]["stage_wall_time_s"] == summary["models"]["MCDS-VSS"]["stage_wall_time_s"]
    assert all(t > 0 for t in recorded.values())
    machine = results["machine"]
    assert machine["packages"]["torch"] == version("torch") and machine["packages"]["timm"] == version("timm")
    assert machine["cpu_kernels"] == torch.backends.cpu.get_cpu_capability()
    assert f"{machine['threads']} torch threads" in table and f"torch {version('torch')}" in table
    stage = json.loads((out / "mcds_vss" / "geometry" / "summary.json").read_text())
    assert stage["machine"]["packages"] == machine["packages"] and stage["machine"]["cpu"] == machine["cpu"]


def test_cpu_name_reads_the_model_name_of_cpuinfo(tmp_path):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC 9R14\nflags\t\t: fpu\n")
    assert cpu_name(cpuinfo) == "AMD EPYC 9R14"
    assert cpu_name(tmp_path / "missing") == (platform.processor() or platform.machine())


def test_the_machine_record_names_every_library_setup_fixes():
    pinned = [line.split("==")[0] for line in (REPO / "scripts" / "constraints.txt").read_text().splitlines()
              if line and not line.startswith("#")]
    assert sorted(pinned) == sorted(PACKAGES)


def _results(depth: float | None, prior: float | None) -> dict:
    references = {} if prior is None else {"layout prior": {"depth": {"abs_rel": prior}}}
    return {"models": {"per-frame": {"summary": {"depth abs-rel": depth}}}, "references": references}


def test_a_stage_1_whose_depth_is_no_better_than_the_layout_prior_is_reported():
    (warning,) = stage1_warnings(_results(2.209, 0.409))
    assert "2.209" in warning and "0.409" in warning and "another seed" in warning
    assert stage1_warnings(_results(0.409, 0.409)) == [warning.replace("2.209", "0.409")]
    assert stage1_warnings(_results(0.227, 0.409)) == []
    assert stage1_warnings(_results(None, 0.409)) == []  # data without depth
    assert stage1_warnings(_results(0.5, None)) == []


def test_a_wheel_ships_every_recipe_where_reproduce_looks_for_them(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "-w",
                    str(tmp_path), str(REPO)], check=True, capture_output=True)
    [wheel] = tmp_path.glob("filterkit-*.whl")
    shipped = {n for n in zipfile.ZipFile(wheel).namelist() if n.endswith(".yaml")}
    recipes = REPO / "recipes"
    assert shipped == {f"filterkit_recipes/{p.relative_to(recipes).as_posix()}" for p in recipes.rglob("*.yaml")}
    assert RECIPES == recipes / "synthetic"  # this checkout's, through the package


def test_every_recipe_is_read_before_the_first_step(tmp_path, monkeypatch):
    recipes = tmp_path / "recipes"
    recipes.mkdir()
    (recipes / "mcds_vss.yaml").write_text(f"extends: {REPO / 'recipes' / 'synthetic' / 'tiny.yaml'}\n")
    monkeypatch.setattr("filterkit.train.engine.train", lambda *a, **k: pytest.fail("trained before the check"))
    with pytest.raises(RecipeError, match="per_frame.yaml"):
        reproduce(tmp_path / "out", recipes=recipes, log=lambda *_: None)
