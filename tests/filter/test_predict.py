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
    assert moves == [None, None]


def test_no_step_leaves_the_state_unmoved():
    p0 = prediction()
    p, intermediates, moves = run_predict_steps([], None, p0)
    assert p.scene is p0.scene and intermediates == {} and moves == []


def test_unknown_intermediates_are_reported():
    with pytest.raises(ValueError, match=r"AddOne reported unknown intermediates \['warped'\]"):
        run_predict_steps([AddOne("ego", "warped")], None, prediction())
