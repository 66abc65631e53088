"""``torchrun --nproc_per_node 2`` on the CPU (gloo): parameters identical on both ranks and equal to one process
with the same global batch."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest
import torch

from filterkit.errors import FilterkitError
from filterkit.recipe.load import load_recipe
from filterkit.train.distributed import pick_device
from filterkit.train.engine import train
from tests.train.conftest import folder_held_elsewhere

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# Trains one stage; every rank also saves the parameters it ends with.
SCRIPT = textwrap.dedent("""
    import sys
    import torch
    from filterkit.recipe.load import load_recipe
    from filterkit.train import engine

    recipe, output, stage = sys.argv[1], sys.argv[2], sys.argv[3]
    run_stage = engine.run_stage

    def run_and_dump(run, model, index, resume_from=None, **kwargs):
        summary = run_stage(run, model, index, resume_from, **kwargs)
        torch.save(model.state_dict(), f"{output}/rank{run.ctx.rank}.pt")
        return summary

    engine.run_stage = run_and_dump
    engine.train(load_recipe(recipe), recipe, stage=stage, output=output)
""")


def torchrun(script, *args) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [REPO, os.environ.get("PYTHONPATH")])),
           "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", str(script), *args]
    return subprocess.run(cmd, check=False, env=env, capture_output=True, text=True, timeout=300)


def test_two_gloo_processes_match_one(tiny_recipe, tmp_path):
    # The depth decoder and the motion update have no BatchNorm, and the photometric loss is a mean over equally
    # many pixels per clip: two processes with 2 clips each then take the steps of one process with 4.
    name = load_recipe(tiny_recipe("base.yaml")).stages[0].name
    recipe_path = tiny_recipe(steps=3, stages=[{"name": name, "batch_size": 4, "trainable": ["depth_decoder",
                              "motion_update"], "losses": {"segmentation": 0.0}}])
    script = tmp_path / "ddp.py"
    script.write_text(SCRIPT)
    out = tmp_path / "ddp"
    out.mkdir()
    done = torchrun(script, recipe_path, out, "1")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    rank0, rank1 = (torch.load(out / f"rank{r}.pt", weights_only=True) for r in (0, 1))
    assert rank0.keys() == rank1.keys()
    for key in rank0:
        assert torch.equal(rank0[key], rank1[key]), key

    single = tmp_path / "single"
    train(load_recipe(recipe_path), recipe_path, stage=1, output=single)
    one = torch.load(single / name / "final.pt", weights_only=True)["model"]
    two = torch.load(out / name / "final.pt", weights_only=True)["model"]
    start = build_start(recipe_path)
    moved = 0
    for key, value in one.items():
        # Adam moves each weight by about lr = 5e-4 per step; the runs differ by float reduction order only
        torch.testing.assert_close(two[key], value, rtol=1e-3, atol=1e-5)
        moved += not torch.equal(value, start[key])
    assert moved >= 4  # both modules trained (weights and biases)
    summary = json.loads((out / name / "summary.json").read_text())
    assert summary["processes"] == {"world_size": 2, "backend": "gloo"}
    assert json.loads((single / name / "summary.json").read_text())["processes"] == {"world_size": 1, "backend": None}


def build_start(recipe_path) -> dict:
    """The weights both runs start from."""
    from filterkit.train.engine import build_model

    return build_model(load_recipe(recipe_path), torch.device("cpu")).state_dict()


# Stage 1 with a loss that is not finite on rank 1 from the first step on.
NAN_ON_RANK_1 = textwrap.dedent("""
    import math, os, sys
    from filterkit.recipe.load import load_recipe
    from filterkit.train import engine, objectives

    recipe, output = sys.argv[1], sys.argv[2]
    real, calls = objectives.TERMS["segmentation"], []

    def nan_on_rank_1(r):
        calls.append(1)  # call 1 is the start check
        return real(r) * math.nan if os.environ["RANK"] == "1" and len(calls) > 1 else real(r)

    objectives.TERMS["segmentation"] = nan_on_rank_1
    engine.train(load_recipe(recipe), recipe, stage=1, output=output)
""")


def test_a_loss_not_finite_on_one_rank_stops_every_rank_and_names_it(tiny_recipe, tmp_path):
    script = tmp_path / "nan.py"
    script.write_text(NAN_ON_RANK_1)
    name = load_recipe(tiny_recipe("base.yaml")).stages[0].name
    done = torchrun(script, tiny_recipe(steps=2, stages=[{"name": name, "batch_size": 4}]), tmp_path / "nan")
    output = done.stdout + done.stderr
    assert done.returncode != 0
    assert "step 1: the loss is not finite (rank 1: segmentation=nan" in output, output[-3000:]
    assert "(rank 0:" not in output


def test_a_folder_another_run_holds_stops_every_rank_at_once(tiny_recipe, tmp_path):
    out = tmp_path / "held"
    out.mkdir()
    script = tmp_path / "train.py"
    script.write_text("import sys\nfrom filterkit.cli import main\nsys.exit(main(sys.argv[1:]))\n")
    with folder_held_elsewhere(out) as holder:
        done = torchrun(script, "train", str(tiny_recipe()), "--output", str(out))
    output = done.stdout + done.stderr
    assert done.returncode != 0
    assert f"error: rank 0: {out} is being written by another run (process {holder.pid} on " in output, output[-3000:]
    assert f"error: rank 1: {out}: rank 0 cannot write into the output folder (its error says why)" in output


def test_one_gpu_per_process(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert pick_device("auto", 1) == torch.device("cuda", 1)
    with pytest.raises(FilterkitError, match=r"LOCAL_RANK 2, but this machine shows 2 GPU\(s\)"):
        pick_device("auto", 2)
    assert pick_device("cpu", 2) == torch.device("cpu")
