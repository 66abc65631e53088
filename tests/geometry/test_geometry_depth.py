"""disp_to_depth: the paper's eq. 11 against hand-computed values."""

import pytest
import torch

from filterkit.geometry import disp_to_depth


def test_disp_to_depth_follows_the_papers_equation():
    disp = torch.tensor([0.0, 0.5, 1.0], dtype=torch.float64)
    depth = disp_to_depth(disp, 0.1, 100.0)
    torch.testing.assert_close(depth[[0, 2]], torch.tensor([0.1, 100.0], dtype=torch.float64))
    assert 1 / depth[1].item() == pytest.approx((1 / 0.1 + 1 / 100) / 2)  # 1 / D is affine in disp
    assert torch.all(depth[1:] > depth[:-1])
    assert disp_to_depth(torch.ones(1), 0.1, 100.0).item() == pytest.approx(100.0, rel=1e-6)  # float32, no loss


def test_disp_to_depth_rejects_a_bad_range():
    with pytest.raises(ValueError, match=r"^d_min, d_max: expected 0 < d_min < d_max, got d_min=10, d_max=1"):
        disp_to_depth(torch.rand(3), 10, 1)
