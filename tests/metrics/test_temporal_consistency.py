"""TemporalConsistency: a known flow, a flickering prediction, occlusions and the ETC-compatible protocol."""

import pytest
import torch

from filterkit.metrics import TemporalConsistency, occlusion_mask
from filterkit.metrics.temporal import resample2d_labels

H, W = 4, 8


def panning_frame(t: int, flicker: bool = False) -> torch.Tensor:
    """Frame ``t`` of a scene moving 1 px right per frame: class 1 on world columns 3 and 4, class 0 elsewhere."""
    world = torch.arange(W) - t
    row = ((world == 3) | (world == 4)).long()
    if flicker:
        row = torch.zeros_like(row)  # the object is missed in this frame
    return row.expand(1, H, W).clone()


def pan_flow() -> torch.Tensor:
    flow = torch.zeros(1, 2, H, W)
    flow[:, 0] = -1.0  # each pixel of t was one column to the left in t - 1
    return flow


def test_shifted_label_map_is_perfectly_consistent_on_the_overlap():
    torch.manual_seed(0)
    prev = torch.randint(0, 5, (2, H, W))
    cur = torch.full_like(prev, 4)
    cur[..., 2:] = prev[..., :-2]  # shifted 2 px right; columns 0, 1 are new and disagree
    cur[..., :2] = (prev[..., :2] + 1) % 5
    flow = torch.zeros(2, 2, H, W)
    flow[:, 0] = -2.0
    meter = TemporalConsistency(num_classes=5)
    meter.update(prev, cur, flow)
    assert meter.compute()["tc"] == 1.0
    assert meter.confusion.sum() == 2 * H * (W - 2)  # the two columns whose source is outside are not counted
    assert meter.compute()["pairs"] == 2


def test_flicker_lowers_tc_by_the_hand_computed_amount():
    stable, flickering = TemporalConsistency(num_classes=2), TemporalConsistency(num_classes=2)
    for t in (1, 2):
        stable.update(panning_frame(t - 1), panning_frame(t), pan_flow())
        flickering.update(panning_frame(t - 1, flicker=t - 1 == 1), panning_frame(t, flicker=t == 1), pan_flow())
    assert stable.compute()["tc"] == 1.0
    # each pair: 28 counted pixels (column 0 has no source); one map has 8 object pixels, the other none, so
    # class 0: intersection 20, union 28 and class 1: intersection 0, union 8; over both pairs 40/56 and 0/16
    result = flickering.compute()
    assert result["tc_per_class"] == pytest.approx([40 / 56, 0.0])
    assert result["tc"] == pytest.approx(5 / 14)


def test_labels_are_sampled_nearest_never_blended():
    prev = torch.tensor([[[0, 2, 2, 2]]])
    flow = torch.full((1, 2, 1, 4), 0.0)
    flow[:, 0] = -0.4  # rounds back to the pixel itself
    meter = TemporalConsistency(num_classes=3)
    meter.update(prev, prev, flow)
    assert meter.compute()["tc_per_class"] == [1.0, None, 1.0]  # no class 1 created between 0 and 2


def test_occlusion_mask_drops_inconsistent_pixels():
    prev = torch.zeros(1, H, W, dtype=torch.long)
    cur = prev.clone()
    cur[:, 1:3, 2:4] = 1  # disagreement exactly where the flows disagree
    back = torch.zeros(1, 2, H, W)
    fwd = torch.zeros(1, 2, H, W)
    fwd[:, 0, 1:3, 2:4] = 5.0  # t - 1 -> t says these pixels moved away: they are occluded in t - 1
    assert occlusion_mask(back, fwd).sum() == H * W - 4
    plain, masked = TemporalConsistency(2), TemporalConsistency(2, occlusion_mask=True)
    plain.update(prev, cur, back)
    masked.update(prev, cur, back, fwd)
    assert plain.compute()["tc"] == pytest.approx((28 / 32 + 0.0) / 2)
    assert masked.compute()["tc"] == 1.0


def test_resample2d_blends_and_truncates_with_border_replication():
    labels = torch.tensor([[[0, 2, 2, 2]]])
    flow = torch.zeros(1, 2, 1, 4)
    flow[:, 0] = 0.5
    assert resample2d_labels(labels, flow).tolist() == [[[1, 2, 2, 2]]]  # 0.5 * 0 + 0.5 * 2 = 1; x = 3.5 clamps


def test_etc_compatible_reproduces_the_published_script():
    pred_prev = torch.tensor([[[0, 2, 2, 2]]])
    pred_cur = torch.tensor([[[0, 2, 2, 2]]])
    flow_prev_to_cur = torch.zeros(1, 2, 1, 4)
    flow_prev_to_cur[:, 0] = 0.5
    for classes, expected in ((3, 1 / 3), (4, 1 / 4)):
        meter = TemporalConsistency(classes, etc_compatible=True)
        meter.update(pred_prev, pred_cur, flow_prev_to_cur=flow_prev_to_cur)
        # warped cur = [1, 2, 2, 2]: class 0 0/1, class 1 0/1, class 2 3/3; absent classes count 0 in the mean
        assert meter.compute()["tc"] == pytest.approx(expected)
        assert meter.confusion.sum() == 4  # border pixels are replicated, never dropped


def test_etc_compatible_warps_the_later_prediction_into_the_earlier_frame():
    meter = TemporalConsistency(2, etc_compatible=True)
    flow_prev_to_cur = -pan_flow()  # a pixel of t - 1 is one column to the right in t
    meter.update(panning_frame(0), panning_frame(1), flow_prev_to_cur=flow_prev_to_cur)
    assert meter.compute()["tc"] == 1.0


def test_missing_flows_are_clear_errors():
    prev = panning_frame(0)
    with pytest.raises(ValueError, match="needs flow_prev_to_cur"):
        TemporalConsistency(2, occlusion_mask=True).update(prev, prev, pan_flow())
    with pytest.raises(ValueError, match="needs flow_cur_to_prev"):
        TemporalConsistency(2).update(prev, prev)
    with pytest.raises(ValueError, match="flow_cur_to_prev and predictions shape"):
        TemporalConsistency(2).update(prev, prev, pan_flow()[..., :4])
    with pytest.raises(ValueError, match="at most one"):
        TemporalConsistency(2, occlusion_mask=True, etc_compatible=True)
