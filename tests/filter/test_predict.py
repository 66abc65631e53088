"""Predict steps run in order, each on what the previous one left; unknown intermediates are errors."""

from __future__ import annotations

import pytest
import torch

from filterkit.filter.predict import Prediction, PredictResult, PredictStep, run_predict_steps
from filterkit.filter.state import Features, FilterState


class AddOne(PredictStep):
    def __init__(self, name: str, report: str = "ego_warped"):
        super().__init__()
        self.name, self.report = name, report

    def forward(self, model, p):
        camera = None if self.name == "keep" else p.scene.new_full((1,), float(len(self.name)))
        return PredictResult(p.scene + 1, camera, {self.report: p.scene + 1})


def prediction() -> Prediction:
    s = torch.zeros(1, 2, 3, 4)
    return Prediction(FilterState(s, Features(s)), Features(s), torch.eye(3)[None], s)


def test_steps_run_in_order_on_the_previous_result():
    p, intermediates, moves = run_predict_steps([AddOne("ego"), AddOne("keep", "object_warped")], None, prediction())
    assert torch.equal(p.scene, torch.full((1, 2, 3, 4), 2.0))
    assert torch.equal(intermediates["ego_warped"], torch.ones(1, 2, 3, 4))
    assert torch.equal(intermediates["object_warped"], p.scene)
    assert p.camera.item() == 3.0  # set by the first step, kept by the second
    assert moves == (None, None)


def test_no_step_leaves_the_state_unmoved():
    p0 = prediction()
    p, intermediates, moves = run_predict_steps([], None, p0)
    assert p.scene is p0.scene and intermediates == {} and moves == ()


class Shift(PredictStep):
    """Moves any map one pixel left, covering all but its last column; records what it was shown."""

    def __init__(self):
        super().__init__()
        self.seen = []

    def forward(self, model, p):
        self.seen.append(p)

        def move(x):
            coverage = torch.ones_like(x[:, :1])
            coverage[..., -1] = 0.0
            return torch.roll(x, -1, dims=-1), coverage

        return PredictResult(move(p.scene)[0], None, {}, move)


def test_each_step_can_move_any_map_as_the_steps_before_it_moved_the_state():
    first, second = Shift(), Shift()
    _, _, moves = run_predict_steps([first, second, AddOne("keep")], None, prediction())
    assert first.seen[0].moves == () and len(second.seen[0].moves) == 1 and len(moves) == 3 and moves[-1] is None
    image = torch.arange(8.0).view(1, 1, 1, 8).expand(1, 3, 2, 8)  # a map on another grid than the state's
    assert torch.equal(first.seen[0].moved(image)[0], image)
    moved, coverage = run_predict_steps([Shift(), Shift()], None, prediction())[0].moved(image)
    assert torch.equal(moved, torch.roll(image, -2, dims=-1))
    # the first move's uncovered last column, moved along by the second, and the second's own
    assert coverage[0, 0, 0].tolist() == [1.0] * 6 + [0.0] * 2
    with pytest.raises(ValueError, match=r"model.predict.0 cannot move maps other than the state \(its Predict"):
        run_predict_steps([AddOne("keep"), Shift()], None, prediction())[0].moved(image)


def test_unknown_intermediates_are_reported():
    with pytest.raises(ValueError, match=r"AddOne reported unknown intermediates \['warped'\]"):
        run_predict_steps([AddOne("ego", "warped")], None, prediction())
