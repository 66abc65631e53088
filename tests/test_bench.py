"""``filterkit bench`` on the tiny recipe: every module is listed with its parameters, the totals are consistent.
Speed itself is not asserted (benchmarks print tables; tests do not time)."""

from __future__ import annotations

import argparse
import json

import pytest
from tiny_checkpoints import TINY, one_thread

from filterkit.arguments import add_bench_arguments
from filterkit.bench import bench, format_table
from filterkit.bench.run import main
from filterkit.errors import FilterkitError
from filterkit.filter.build import build_filter
from filterkit.recipe import load_recipe
from tests.conftest import REPO


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    with one_thread():
        yield


def test_bench_reports_every_module_and_stage():
    if not TINY.exists():
        pytest.skip("recipes/synthetic/tiny.yaml is not there yet")
    result = bench(TINY, size=(32, 64), repeats=1, warmup=0, train_batch=2)
    recipe = load_recipe(TINY)
    model = build_filter(recipe.model)
    expected = {name: sum(p.numel() for p in m.parameters()) for name, m in model.paper_modules().items()}
    expected.update(ego_motion_compensation=0, object_motion_compensation=0)
    assert {name: row["params"] for name, row in result["modules"].items()} == expected
    assert list(result["modules"])[:2] == ["image_encoder", "motion_encoder"]  # the paper's table order
    assert result["filter"]["params"] == sum(p.numel() for p in model.parameters())
    assert result["per_frame"]["params"] == expected["image_encoder"] + expected["segmentation_decoder"]
    assert result["ratio"] == pytest.approx(result["filter"]["ms"] / result["per_frame"]["ms"])
    assert all(row["ms"] > 0 for name, row in result["modules"].items())
    assert set(result["training"]) == {s.name for s in recipe.stages}
    assert all(m["batch"] == 2 and m["ms"] > 0 and m["peak_mib"] > 0 for m in result["training"].values())
    table = format_table(result)
    assert "| object motion compensation | 0 |" in table and "filter / per-frame" in table
    seconds = result["training"]["temporal"]["ms"] / 1000
    assert f"| temporal | 2 | {seconds:.3f} | {result['training']['temporal']['peak_mib']:.0f} |" in table


def test_modules_that_do_not_run_at_inference_have_no_time_and_the_json_is_strict(tmp_path, capsys):
    per_frame = REPO / "recipes" / "synthetic" / "per_frame.yaml"  # a pose head and depth decoder, no ego step
    result = bench(per_frame, size=(32, 64), repeats=1, warmup=0, training=False)
    idle = {name for name, row in result["modules"].items() if row["ms"] is None}
    assert idle == {"motion_encoder", "motion_update", "ego_motion_decoder", "depth_decoder"}
    assert all(result["modules"][name]["fps"] is None and result["modules"][name]["params"] > 0 for name in idle)
    assert "| depth decoder | " in format_table(result) and "–" in format_table(result)
    json.loads(json.dumps(result, allow_nan=False))


def test_size_must_fit_the_stride():
    if not TINY.exists():
        pytest.skip("recipes/synthetic/tiny.yaml is not there yet")
    with pytest.raises(FilterkitError, match=r"^--size 60x128: the filter runs on frames whose height and width are "
                                             r"positive multiples of its stride 8, e.g. 56x128$"):
        bench(TINY, size=(60, 128), repeats=1, warmup=0, training=False)
    with pytest.raises(FilterkitError, match=r"--size 8x16: the filter does not run on frames of this size \(a state "
                                             r"grid of 1x2\): .*[Pp]adding"):
        bench(TINY, size=(8, 16), repeats=1, warmup=0, training=False)


def test_a_teacher_that_cannot_be_built_leaves_only_its_stage_unmeasured(tmp_path):
    recipe = tmp_path / "raft.yaml"  # the residual-flow stage with a RAFT teacher whose weights are not there
    recipe.write_text(f"extends: {TINY}\nstages:\n  - name: residual_flow\n    flow_teacher: {{name: raft, args: "
                      "{model: raft_small, weights: no/such.pth}}\n")
    result = bench(recipe, size=(32, 64), repeats=1, warmup=0, train_batch=2)
    memory = result["training"]
    assert memory["residual_flow"]["peak_mib"] is None
    assert memory["residual_flow"]["not_measured"].startswith("stages.1: flow_teacher.args.weights: RAFT weights file "
                                                              "'no/such.pth' does not exist")
    assert "not_measured" not in memory["geometry"] and result["filter"]["ms"] > 0
    assert "residual_flow: not measured: stages.1: flow_teacher.args.weights" in format_table(result)


def test_a_size_too_small_for_a_plugin_is_an_error_naming_it():
    with pytest.raises(FilterkitError, match=r"--size 64x128: the filter does not run on frames of this size \(a state "
                                             r"grid of 8x16\): .*too small for corr_levels=4"):
        bench(REPO / "recipes/cityscapes/ablations/flow_only.yaml", size=(64, 128), repeats=1, warmup=0,
              training=False)


def test_command_line_json(capsys):
    if not TINY.exists():
        pytest.skip("recipes/synthetic/tiny.yaml is not there yet")
    parser = argparse.ArgumentParser()
    add_bench_arguments(parser)
    args = parser.parse_args([str(TINY), "--size", "32x64", "--json", "--repeats", "1", "--warmup", "0",
                              "--no-training", "--threads", "1"])
    assert main(args) == 0
    out, err = capsys.readouterr()
    result = json.loads(out)  # the progress goes to stderr
    assert result["size"] == [32, 64] and result["threads"] == 1 and result["training"] == {}
    assert err.splitlines() == ["bench: 32x64, 6-frame clips, 0 warm-up and 1 timed runs of each measure",
                                "bench: timing each module", "bench: timing the filter",
                                "bench: timing the per-frame model"]
