"""A run killed with SIGKILL mid-stage and resumed ends bitwise where an uninterrupted run ends; a checkpoint cut
short is never the one resumed from (the newest complete one is)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap

import pytest
import torch

from filterkit.errors import FilterkitError
from filterkit.recipe.load import load_recipe
from filterkit.train import engine
from tests.train.conftest import folder_held_elsewhere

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
    # a log window (3 steps) that a checkpoint (every 2) cuts: the resumed run logs the window's mean all the same
    recipe_path = tiny_recipe(steps=6, output={"checkpoint_every": 2, "log_every": 3})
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
    summary = json.loads((killed / stage / "summary.json").read_text())
    assert summary["start_step"] == 2 and summary["wall_s"] > summary["run_wall_s"] > 0
    assert (f"4 steps in {summary['run_wall_s']:.1f} s ({summary['samples_per_s']:.1f} samples/s, "
            f"{summary['wall_s']:.1f} s with the runs before)") in resumed.stdout
    assert_bitwise(final_state(killed, stage), final_state(reference, stage))
    def logged(output):
        return [{k: v for k, v in json.loads(x).items() if k not in ("samples_per_s", "time")}
                for x in (output / "metrics.jsonl").read_text().splitlines()]

    assert [r["step"] for r in logged(killed)] == [3, 6]  # the line of step 3 written before the kill is not doubled
    assert logged(killed) == logged(reference)


def test_a_stage_resumed_with_another_batch_counts_the_clips_its_steps_took(tiny_recipe, tmp_path):
    """Each run adds its steps times its batch: the stream goes on after them on every later resume."""
    script = tmp_path / "run_stage.py"
    script.write_text(SCRIPT)
    out, stage = tmp_path / "out", "geometry"
    two = tiny_recipe("two.yaml", steps=6, output={"checkpoint_every": 2})
    four = tiny_recipe("four.yaml", steps=6, output={"checkpoint_every": 2}, stages=[{"name": stage, "batch_size": 4}])
    assert run(script, two, out, kill_at=2).returncode == -signal.SIGKILL
    resumed = run(script, four, out, kill_at=4, resume=True)
    assert resumed.returncode == -signal.SIGKILL, resumed.stderr[-2000:]
    assert torch.load(out / stage / "step_0000004.pt", weights_only=True)["clips"] == 2 * 2 + 2 * 4
    assert run(script, four, out, resume=True).returncode == 0
    assert final_state(out, stage)["clips"] == 2 * 2 + 4 * 4


# Stage 1 whose lock-in check fails once (the first time a marker file is missing): the stage starts again.
FAILS_ONCE = textwrap.dedent("""
    import pathlib
    from filterkit.train import lock_in, loop

    class FailsOnce(lock_in.LockInWatch):
        def check(self, done, ctx, wall_s):
            marker = pathlib.Path(sys.argv[2]) / "failed_once"
            if self.spec is not None and done == self.spec.step and not marker.exists():
                marker.touch()
                raise lock_in.NotLockedIn("flat", wall_s)

    loop.LockInWatch = FailsOnce
""")


def test_a_run_killed_as_its_stage_starts_again_resumes_in_that_attempt(tiny_recipe, tmp_path):
    first = load_recipe(tiny_recipe("base.yaml")).stages[0]
    recipe_path = tiny_recipe(steps=4, stages=[{"name": first.name, "lock_in": {"step": 2, "min_smoothness": 1e-9}}],
                              output={"checkpoint_every": 2, "log_every": 1})
    script = tmp_path / "run_stage.py"
    script.write_text(SCRIPT.replace("checkpoint.save_atomic = save_then_die", FAILS_ONCE
                                     + "checkpoint.save_atomic = save_then_die"))
    reference = tmp_path / "reference"
    assert run(script, recipe_path, reference).returncode == 0
    killed = tmp_path / "killed"
    died = run(script, recipe_path, killed, kill_at=0)  # right after the second attempt's first checkpoint
    assert died.returncode == -signal.SIGKILL, died.stderr[-2000:]
    assert "attempt 1 of 3: flat; starting it again" in died.stdout
    resumed = run(script, recipe_path, killed, resume=True)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"resuming stage 1 '{first.name}' at step 0" in resumed.stdout and "flat" not in resumed.stdout
    assert_bitwise(final_state(killed, first.name), final_state(reference, first.name))
    assert final_state(killed, first.name)["attempt"] == 1


def test_a_run_killed_between_final_and_summary_writes_them_when_resumed(tiny_recipe, tmp_path):
    recipe_path = tiny_recipe(steps=2, output={"checkpoint_every": 1, "log_every": 1})
    stage = load_recipe(recipe_path).stages[0].name
    script = tmp_path / "run_stage.py"
    script.write_text(SCRIPT)
    killed = tmp_path / "killed"
    died = run(script, recipe_path, killed, kill_at=2)  # right after final.pt, before validation and summary.json
    assert died.returncode == -signal.SIGKILL, died.stderr[-2000:]
    assert (killed / stage / "final.pt").exists() and not (killed / stage / "summary.json").exists()
    resumed = run(script, recipe_path, killed, resume=True)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "stopped before its summary; validating it" in resumed.stdout
    summary = json.loads((killed / stage / "summary.json").read_text())
    assert summary["steps"] == 2 and summary["validation"]
    last = json.loads((killed / "metrics.jsonl").read_text().splitlines()[-1])
    assert last["step"] == 2 and summary["loss"]["loss"] == last["loss"]  # the last line the stage logged
    assert sorted(p.name for p in (killed / stage).iterdir()) == ["final.pt", "summary.json"]


def test_a_second_run_into_a_folder_that_a_run_is_writing_is_refused_and_a_killed_writer_holds_nothing(
        tiny_recipe, tmp_path):
    recipe_path = tiny_recipe(steps=1)
    out = tmp_path / "out"
    out.mkdir()
    with folder_held_elsewhere(out) as holder:
        with pytest.raises(FilterkitError) as refused:
            engine.train(load_recipe(recipe_path), recipe_path)
        assert str(refused.value).startswith(f"{out} is being written by another run (process {holder.pid} on ")
        assert not (out / "recipe.yaml").exists()  # refused before anything is written
    assert engine.train(load_recipe(recipe_path), recipe_path)["output"] == str(out)  # the kill freed the lock


def test_a_validation_that_fails_names_its_stage_and_resume_validates_it_once_the_file_is_fixed(
        tiny_recipe, tmp_path, monkeypatch, capsys):
    from filterkit.errors import DataError
    from filterkit.train import loop

    recipe_path = tiny_recipe(steps=1)
    real = loop.validate_stage

    def broken_file(*args, **kwargs):
        raise DataError("cannot decode image (corrupt or not an image): val/0007.png")

    monkeypatch.setattr(loop, "validate_stage", broken_file)
    with pytest.raises(DataError) as failed:
        engine.train(load_recipe(recipe_path), recipe_path, stage=1)
    stage = load_recipe(recipe_path).stages[0].name
    assert failed.value.user_message() == (
        "cannot decode image (corrupt or not an image): val/0007.png\n"
        f"in the validation at the end of stage 1 {stage!r}, whose final.pt is written: with the file fixed or "
        "removed, --resume validates it and goes on (`filterkit recipe check --all-data` reads every clip of every "
        "split the stages read)")
    folder = tmp_path / "out" / stage
    assert sorted(p.name for p in folder.iterdir()) == ["final.pt"]
    monkeypatch.setattr(loop, "validate_stage", real)
    capsys.readouterr()
    engine.train(load_recipe(recipe_path), recipe_path, stage=1, resume=True)
    out = capsys.readouterr().out
    assert "finished in an earlier run that stopped before its summary; validating it" in out
    assert "resuming stage" not in out and (folder / "summary.json").exists()
