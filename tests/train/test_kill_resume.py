"""A run killed with SIGKILL mid-stage and resumed ends bitwise where an uninterrupted run ends; a checkpoint cut
short is never the one resumed from (the newest complete one is)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap

import torch

from filterkit.recipe.load import load_recipe

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# Runs stage 1; with a kill step, the process SIGKILLs itself right after writing that step's checkpoint.
SCRIPT = textwrap.dedent("""
    import os, signal, sys
    from filterkit.recipe.load import load_recipe
    from filterkit.train import checkpoint, engine

    recipe, output, kill_at, resume = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4] == "resume"
    save = checkpoint.save_atomic

    def save_then_die(payload, path):
        written = save(payload, path)
        if payload["step"] == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        return written

    checkpoint.save_atomic = save_then_die
    engine.train(load_recipe(recipe), recipe, stage=1, resume=resume, output=output)
""")


def run(script, recipe, output, kill_at: int = -1, resume: bool = False) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [REPO, os.environ.get("PYTHONPATH")])),
           "OMP_NUM_THREADS": "1"}
    args = [str(script), str(recipe), str(output), str(kill_at), "resume" if resume else "fresh"]
    return subprocess.run([sys.executable, *args], check=False, env=env, capture_output=True, text=True, timeout=300)


def final_state(output, stage: str) -> dict:
    return torch.load(output / stage / "final.pt", weights_only=True)


def assert_bitwise(a: dict, b: dict) -> None:
    assert a["model"].keys() == b["model"].keys()
    for key in a["model"]:
        assert torch.equal(a["model"][key], b["model"][key]), key
    for pa, pb in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        for k in pa:
            assert torch.equal(torch.as_tensor(pa[k]), torch.as_tensor(pb[k])), k


def test_sigkill_then_resume_is_bitwise_equal(tiny_recipe, tmp_path):
    recipe_path = tiny_recipe(steps=6, output={"checkpoint_every": 2, "log_every": 1})
    stage = load_recipe(recipe_path).stages[0].name
    script = tmp_path / "run_stage.py"
    script.write_text(SCRIPT)

    reference = tmp_path / "reference"  # uninterrupted, in a fresh process as the others
    assert run(script, recipe_path, reference).returncode == 0

    killed = tmp_path / "killed"
    died = run(script, recipe_path, killed, kill_at=4)
    assert died.returncode == -signal.SIGKILL, died.stderr[-2000:]
    assert not (killed / stage / "final.pt").exists()
    assert sorted(p.name for p in (killed / stage).iterdir()) == ["step_0000002.pt", "step_0000004.pt"]
    newest = killed / stage / "step_0000004.pt"  # as a write cut short by a full disk would leave it
    newest.write_bytes(newest.read_bytes()[:1000])

    resumed = run(script, recipe_path, killed, resume=True)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "skipping damaged checkpoint" in resumed.stdout and "step_0000004.pt" in resumed.stdout
    assert f"resuming stage 1 '{stage}' at step 2" in resumed.stdout
    assert_bitwise(final_state(killed, stage), final_state(reference, stage))
    steps = [json.loads(x)["step"] for x in (killed / "metrics.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3, 4, 5, 6]  # the lines of steps 3 and 4 written before the kill are not doubled
