"""The lock-in check: a stage whose inverse depth is flat at its check starts again with another order of clips."""

from __future__ import annotations

import json

import pytest
import torch

from filterkit.errors import FilterkitError
from filterkit.recipe.load import load_recipe
from filterkit.recipe.schema import LockInSpec
from filterkit.train import loop
from filterkit.train.distributed import Distributed
from filterkit.train.engine import train
from filterkit.train.lock_in import WINDOW, LockInWatch, NotLockedIn, stage_data_seed
from filterkit.train.run import Tally

ALONE = Distributed()


def watched(values: list[float], step: int, min_smoothness: float) -> None:
    watch = LockInWatch(LockInSpec(step=step, min_smoothness=min_smoothness), torch.device("cpu"))
    for done, value in enumerate(values, start=1):
        watch.update(done, {"smoothness": torch.tensor(value), "photometric": torch.tensor(1.0)})
        watch.check(done, ALONE, wall_s=float(done))


def test_the_check_averages_the_window_before_its_step():
    watched([0.0] * 10 + [0.02] * WINDOW, step=10 + WINDOW, min_smoothness=0.01)  # the flat start lies before it
    with pytest.raises(NotLockedIn, match=rf"after step {10 + WINDOW} the inverse depth is flat \(smoothness 0.005, "
                                          rf"the mean of its last {WINDOW} steps, below lock_in.min_smoothness 0.01\)"):
        watched([0.02] * 10 + [0.01] * (WINDOW // 2) + [0.0] * (WINDOW // 2), step=10 + WINDOW, min_smoothness=0.01)
    watched([0.0] * 5, step=10, min_smoothness=0.01)  # not there yet
    with pytest.raises(NotLockedIn, match=r"after step 4 .*\(smoothness 0.0025, the mean of its last 4 steps"):
        watched([0.01, 0.0, 0.0, 0.0], step=4, min_smoothness=0.01)  # a check before a whole window


def test_the_first_attempt_keeps_the_order_of_clips_and_each_restart_draws_another():
    assert [stage_data_seed(3, 1, 0), stage_data_seed(3, 2, 0)] == [4, 5]
    assert len({stage_data_seed(3, 1, attempt) for attempt in range(4)}) == 4
    assert Tally.of({"skipped": 1, "wall_s": 2.0, "attempt": 2}) == Tally(1, 2.0, 2)  # what a step checkpoint stores


def test_a_stage_that_fails_its_check_starts_again_with_another_order(tiny_recipe, tmp_path, monkeypatch, capsys):
    seeds, failures = [], []
    real_seed = loop.stage_data_seed
    monkeypatch.setattr(loop, "stage_data_seed", lambda *a: seeds.append(a) or real_seed(*a))

    class FailsOnce(LockInWatch):
        def check(self, done, ctx, wall_s):
            if self.spec is not None and done == self.spec.step and not failures:
                failures.append(done)
                raise NotLockedIn("flat", wall_s)

    monkeypatch.setattr(loop, "LockInWatch", FailsOnce)
    first = load_recipe(tiny_recipe("base.yaml")).stages[0]
    path = tiny_recipe(steps=3, stages=[{"name": first.name, "lock_in": {"step": 2, "min_smoothness": 1e-9}}])
    result = train(load_recipe(path), path, stage=1)
    summary = result["stages"][first.name]
    assert summary["attempts"] == 2 and failures == [2]
    assert [s[2] for s in seeds] == [0, 1]  # (seed, stage, attempt)
    assert f"stage 1 '{first.name}', attempt 1 of 3: flat; starting it again" in capsys.readouterr().out
    lines = [json.loads(x) for x in (tmp_path / "out" / "metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in lines] == [1, 2, 3]  # the failed attempt's lines are let go
    assert summary["wall_s"] > summary["run_wall_s"] > 0  # the failed attempt's time counts
    final = torch.load(tmp_path / "out" / first.name / "final.pt", weights_only=True)
    assert final["attempt"] == 1


def test_every_attempt_failing_is_an_error(tiny_recipe):
    first = load_recipe(tiny_recipe("base.yaml")).stages[0]
    path = tiny_recipe(steps=3, stages=[{"name": first.name,
                                         "lock_in": {"step": 2, "min_smoothness": 1e9, "attempts": 2}}])
    with pytest.raises(FilterkitError, match=rf"stage 1 '{first.name}', attempt 2 of 2: after step 2 the inverse "
                                             r"depth is flat .*; every attempt failed: try another seed"):
        train(load_recipe(path), path, stage=1)


def test_the_check_needs_the_smoothness_term_and_a_step_before_the_last(tiny_recipe):
    first = load_recipe(tiny_recipe("base.yaml")).stages[0]
    with pytest.raises(Exception, match=r"lock_in.step \(3\) must come before the last step \(3\)"):
        load_recipe(tiny_recipe(steps=3, stages=[{"name": first.name, "lock_in": {"step": 3, "min_smoothness": 1}}]))
    with pytest.raises(Exception, match=r"lock_in reads the smoothness loss term, which this stage does not weight"):
        load_recipe(tiny_recipe(steps=3, stages=[{"name": first.name, "losses": {"smoothness": 0.0},
                                                  "lock_in": {"step": 1, "min_smoothness": 1}}]))
