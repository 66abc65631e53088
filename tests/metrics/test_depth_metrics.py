"""Depth measures on analytic cases: a prediction right up to scale, a known constant error, the references."""

import math

import numpy as np
import pytest
import torch

from filterkit.metrics import DEPTH_MEASURES, DepthMetrics, constant_depth, depth_errors, layout_prior
from filterkit.metrics.depth import median

GT = torch.tensor([[1.0, 2.0], [4.0, 8.0]]).view(1, 1, 2, 2)


def test_prediction_right_up_to_scale_is_perfect_after_median_scaling():
    meter = DepthMetrics(max_depth=80.0)
    meter.update(2.0 * GT, GT)
    result = meter.compute()
    assert result["abs_rel"] == pytest.approx(0.0, abs=1e-12)
    assert result["rmse"] == pytest.approx(0.0, abs=1e-12)
    assert result["delta1"] == 1.0
    assert result["scale_median"] == pytest.approx(0.5)


def test_each_image_of_a_batch_is_median_scaled_on_its_own():
    meter = DepthMetrics(max_depth=80.0)
    meter.update(torch.cat([2.0 * GT, 5.0 * GT]), torch.cat([GT, GT]))  # one scale for both would err on each
    result = meter.compute()
    assert result["abs_rel"] == pytest.approx(0.0, abs=1e-12) and result["delta1"] == 1.0
    assert result["images"] == 2 and result["scale_median"] == pytest.approx(0.35)


def test_scale_spread_is_relative_to_the_median_scale():
    # per-image scale factors 1, 2 and 3 (each image predicted at 1, 1/2 and 1/3 of the truth): median 2, and the
    # spread of 1/2, 1 and 3/2 is sqrt(1/6) whatever the model's own scale
    for unit in (1.0, 40.0):
        meter = DepthMetrics(max_depth=80.0)
        for factor in (1.0, 2.0, 3.0):
            meter.update(GT / (factor * unit), GT)
        result = meter.compute()
        assert result["scale_median"] == pytest.approx(2.0 * unit)
        assert result["scale_std"] == pytest.approx(math.sqrt(1.0 / 6.0))


def test_twice_too_deep_without_scaling_by_hand():
    meter = DepthMetrics(max_depth=80.0, median_scaling=False)
    meter.update(2.0 * GT, GT)
    result = meter.compute()
    g = GT.flatten().double()
    assert result["abs_rel"] == pytest.approx(1.0)  # |2g - g| / g
    assert result["sq_rel"] == pytest.approx(float(g.mean()))  # (2g - g)^2 / g = g
    assert result["rmse"] == pytest.approx(float(g.square().mean().sqrt()))
    assert result["rmse_log"] == pytest.approx(math.log(2.0))
    assert (result["delta1"], result["delta2"], result["delta3"]) == (0.0, 0.0, 0.0)  # 2 > 1.25 ** 3 = 1.953
    assert "scale_median" not in result


def test_measures_average_over_images_and_ignore_out_of_range_ground_truth():
    meter = DepthMetrics(min_depth=0.5, max_depth=5.0, median_scaling=False)
    gt = torch.tensor([[2.0, 4.0], [0.0, 9.0]]).view(1, 1, 2, 2)  # 0 and 9 are not evaluated
    pred = torch.tensor([[3.0, 4.0], [1.0, 1.0]]).view(1, 1, 2, 2)
    meter.update(torch.cat([pred, GT]), torch.cat([gt, GT]), valid=torch.cat([gt > 0, GT < 3]))
    # image 1: abs rel (0.5 + 0) / 2; image 2 evaluates 1 and 2 exactly
    assert meter.compute()["abs_rel"] == pytest.approx(0.125)
    assert meter.compute()["images"] == 2


def test_predictions_are_clamped_to_the_depth_range():
    meter = DepthMetrics(max_depth=10.0, median_scaling=False)
    meter.update(torch.full((1, 1, 1, 1), 1000.0), torch.full((1, 1, 1, 1), 5.0))
    assert meter.compute()["abs_rel"] == pytest.approx(1.0)  # 1000 clamped to 10


def test_depth_errors_delta_thresholds():
    e = depth_errors(torch.tensor([1.0, 1.3, 1.6, 2.0]), torch.ones(4))
    assert [float(e[f"delta{k}"]) for k in (1, 2, 3)] == [0.25, 0.5, 0.75]
    assert set(e) == set(DEPTH_MEASURES)


def test_layout_prior_is_the_per_pixel_median_of_valid_values():
    depths = torch.tensor([[1.0, 10.0], [2.0, 30.0], [3.0, 20.0], [100.0, 0.0]]).view(4, 1, 1, 2)
    valid = torch.tensor([[True, True], [True, True], [True, True], [False, True]]).view(4, 1, 1, 2)
    prior = layout_prior(depths, valid)
    assert prior.tolist() == [[[2.0, 20.0]]]  # pixel 0: 100 is invalid; pixel 1: 0 is missing


def test_layout_prior_beats_a_constant_map_on_a_shared_layout():
    rows = torch.linspace(5.0, 50.0, 6).view(1, 1, 6, 1).expand(1, 1, 6, 4)
    train = rows * torch.tensor([0.9, 1.0, 1.1]).view(3, 1, 1, 1)
    test_gt = rows * 1.05
    prior_meter, constant_meter = DepthMetrics(), DepthMetrics()
    prior_meter.update(layout_prior(train)[None], test_gt)
    constant_meter.update(constant_depth(test_gt), test_gt)
    assert prior_meter.compute()["abs_rel"] == pytest.approx(0.0, abs=1e-6)  # the layout up to scale
    # a constant map scaled to the median (27.5 * 1.05) errs by |27.5 - r| / r averaged over the six rows r
    r = torch.linspace(5.0, 50.0, 6).double()
    assert constant_meter.compute()["abs_rel"] == pytest.approx(float(((27.5 - r).abs() / r).mean()))


def test_median_is_numpys_with_nan_ignored():
    values = torch.tensor([[4.0, 1.0, float("nan"), 2.0], [3.0, 9.0, 5.0, 7.0], [0.5, 8.0, 1.5, float("nan")]])
    assert median(values, dim=1).tolist() == np.nanmedian(values.numpy(), axis=1).tolist() == [2.0, 6.0, 1.5]
    assert median(values.T, dim=0).tolist() == [2.0, 6.0, 1.5]
    assert median(torch.full((2, 3), float("nan")), dim=1).isnan().all()
    assert median(torch.tensor([1.0, 2.0, 4.0, 8.0])).item() == 3.0  # torch.median gives the lower, 2.0


def test_median_scaling_uses_the_mean_of_the_two_middle_values():
    gt = torch.tensor([1.0, 2.0, 4.0, 8.0]).view(1, 1, 1, 4)
    meter = DepthMetrics(max_depth=80.0)
    meter.update(torch.ones_like(gt), gt)
    assert meter.compute()["scale_median"] == pytest.approx(3.0)


def test_bad_input_is_reported():
    with pytest.raises(ValueError, match="pred and gt shape"):
        DepthMetrics().update(GT, GT[..., :1])
    with pytest.raises(ValueError, match="min_depth < max_depth"):
        DepthMetrics(min_depth=5.0, max_depth=1.0)
    with pytest.raises(ValueError, match="no valid"):
        layout_prior(torch.zeros(2, 1, 2, 2))
