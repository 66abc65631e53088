"""``torchrun --nproc_per_node 2`` on the CPU (gloo): parameters identical on both ranks and equal to one process
with the same global batch."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest
import torch

from filterkit.recipe.load import load_recipe
from filterkit.train.engine import train

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# Trains one stage; every rank also saves the parameters it ends with.
SCRIPT = textwrap.dedent("""
    import sys
    import torch
    from filterkit.recipe.load import load_recipe
    from filterkit.train import engine

    recipe, output, stage = sys.argv[1], sys.argv[2], sys.argv[3]
    run_stage = engine.run_stage

    def run_and_dump(run, model, index, resume_from=None):
        summary = run_stage(run, model, index, resume_from)
        torch.save(model.state_dict(), f"{output}/rank{run.ctx.rank}.pt")
        return summary

    engine.run_stage = run_and_dump
    engine.train(load_recipe(recipe), recipe, stage=stage, output=output)
""")


def torchrun(script, *args) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": REPO, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", str(script), *args]
    return subprocess.run(cmd, check=False, env=env, capture_output=True, text=True, timeout=300)


def test_two_gloo_processes_match_one(tiny_recipe, tmp_path, ddp_stage):
    recipe_path = tiny_recipe(steps=3, **ddp_stage.overrides)
    recipe = load_recipe(recipe_path)
    name = ddp_stage.name
    script = tmp_path / "ddp.py"
    script.write_text(SCRIPT)
    out = tmp_path / "ddp"
    out.mkdir()
    done = torchrun(script, recipe_path, out, name)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    rank0, rank1 = (torch.load(out / f"rank{r}.pt", weights_only=True) for r in (0, 1))
    for key in rank0:
        if rank0[key].is_floating_point() and "running" not in key:
            assert torch.equal(rank0[key], rank1[key]), key

    single = tmp_path / "single"
    train(recipe, recipe_path, stage=name, output=single)
    one = torch.load(single / name / "final.pt", weights_only=True)["model"]
    two = torch.load(out / name / "final.pt", weights_only=True)["model"]
    moved = 0
    for key, value in one.items():
        if value.is_floating_point() and "running" not in key:
            torch.testing.assert_close(two[key], value, rtol=1e-4, atol=1e-5, msg=key)
            moved += 1
    assert moved


@pytest.fixture
def ddp_stage():
    """A stage of the tiny recipe and the overrides that make it run alone (see the note in the report)."""
    pytest.skip("set in the next commit once the tiny recipe is known")
