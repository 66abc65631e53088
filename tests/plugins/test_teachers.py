"""Flow teachers: the flow points from the target's pixels into the source (backward_warp(source, flow) ~ target)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from torchvision.models.optical_flow import raft_small

from filterkit.data.sample import Clip
from filterkit.errors import CheckpointError, DataError
from filterkit.geometry import backward_warp
from filterkit.registry import build


def texture(H: int = 48, W: int = 64) -> torch.Tensor:
    """A smooth random texture (B, 3, H, W) that optical flow can lock on to."""
    noise = torch.rand(1, 3, H // 4, W // 4, generator=torch.Generator().manual_seed(0))
    return F.interpolate(noise, size=(H, W), mode="bicubic", align_corners=False).clamp(0, 1)


def test_opencv_dis_recovers_a_shift():
    target = texture()
    source = torch.roll(target, shifts=3, dims=-1)  # source(p) = target(p - 3): target(p) = source(p + 3)
    flow = build("flow_teachers", "opencv_dis", {})(source, target)
    inner = (..., slice(8, -8), slice(8, -8))
    assert flow.shape == (1, 2, 48, 64) and flow.dtype == torch.float32
    assert torch.allclose(flow[0, 0, 8:-8, 8:-8], torch.tensor(3.0), atol=0.3)
    assert flow[0, 1, 8:-8, 8:-8].abs().max() < 0.3
    warped, _ = backward_warp(source, flow)
    assert (warped - target)[inner].abs().mean() < 0.02


def test_opencv_dis_refines_to_its_finest_scale():
    target = texture(64, 96)
    source = torch.roll(target, shifts=2, dims=-1)
    dis = build("flow_teachers", "opencv_dis", {"finest_scale": 0})
    assert dis.settings == {"setFinestScale": 0} and build("flow_teachers", "opencv_dis", {}).settings == {}
    flow = dis(source, target)
    assert torch.allclose(flow[0, 0, 8:-8, 8:-8], torch.tensor(2.0), atol=0.2)
    with pytest.raises(ValueError, match="finest_scale"):
        build("flow_teachers", "opencv_dis", {"finest_scale": -1})


def test_opencv_dis_settings_override_the_preset():
    target = texture(64, 96)
    source = torch.roll(target, shifts=2, dims=-1)
    preset = build("flow_teachers", "opencv_dis", {"finest_scale": 0})(source, target)
    larger = build("flow_teachers", "opencv_dis", {"finest_scale": 0, "patch_size": 12,
                                                   "variational_refinement_iterations": 15})
    assert larger.settings == {"setFinestScale": 0, "setPatchSize": 12, "setVariationalRefinementIterations": 15}
    flow = larger(source, target)
    assert not torch.equal(flow, preset)  # the settings reach OpenCV
    assert torch.allclose(flow[0, 0, 8:-8, 8:-8], torch.tensor(2.0), atol=0.2)
    with pytest.raises(ValueError, match="patch_size"):
        build("flow_teachers", "opencv_dis", {"patch_size": 1})


def test_opencv_dis_spreads_a_batch_over_threads_and_keeps_its_order():
    target = texture(64, 96).expand(3, -1, -1, -1)
    source = torch.stack([torch.roll(target[i], shifts=i + 1, dims=-1) for i in range(3)])  # shifts 1, 2, 3 px
    dis = build("flow_teachers", "opencv_dis", {"finest_scale": 0})
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        alone = dis(source, target)
        torch.set_num_threads(2)
        pooled = dis(source, target)
    finally:
        torch.set_num_threads(threads)
    assert torch.equal(pooled, alone)
    for i in range(3):
        assert torch.allclose(pooled[i, 0, 8:-8, 8:-8], torch.tensor(i + 1.0), atol=0.2)


def clip(flow: torch.Tensor, residual: torch.Tensor, ids=(4, 5)) -> Clip:
    B, _, H, W = flow.shape
    return Clip(images=torch.rand(B, 2, 3, H, W), K=torch.eye(3).expand(B, 3, 3), labels=torch.zeros(B, 2, H, W),
                label_mask=torch.zeros(B, 2, dtype=torch.bool), frame_ids=torch.tensor([ids] * B),
                flow=torch.stack([flow, torch.zeros_like(flow)], 1),
                residual_flow=torch.stack([residual, torch.zeros_like(residual)], 1))


def test_ground_truth_inverts_the_forward_flow_of_an_earlier_source():
    H, W = 16, 20
    x = torch.arange(W, dtype=torch.float32).expand(H, W)
    forward = torch.stack([0.1 * x + 1.0, torch.full((H, W), -0.5)])[None]  # affine: F(p) = A p + b
    residual = torch.stack([torch.full((H, W), 0.25), torch.zeros(H, W)])[None]
    teacher = build("flow_teachers", "ground_truth", {"kind": "flow", "inversion_iterations": 30})
    back = teacher(torch.rand(1, 3, H, W), torch.rand(1, 3, H, W), clip=clip(forward, residual), pair=(0, 1))
    # B(q) = -F(q + B(q)): for F_x = 0.1 x + 1, B_x(q) = -(0.1 q_x + 1) / 1.1
    inner = (0, 0, slice(2, -2), slice(2, -6))
    assert torch.allclose(back[inner], (-(0.1 * x + 1.0) / 1.1)[2:-2, 2:-6], atol=1e-4)
    assert torch.allclose(back[0, 1], torch.tensor(0.5))
    residual_teacher = build("flow_teachers", "ground_truth", {"kind": "residual_flow"})
    res = residual_teacher(torch.rand(1, 3, H, W), torch.rand(1, 3, H, W), clip=clip(forward, residual), pair=(0, 1))
    assert torch.allclose(res[inner], torch.tensor(-0.25))


def test_ground_truth_of_a_later_source_is_the_targets_forward_flow():
    forward, residual = torch.rand(1, 2, 8, 8), torch.rand(1, 2, 8, 8)
    teacher = build("flow_teachers", "ground_truth", {"kind": "flow"})
    assert teacher.needs_clip
    assert torch.equal(teacher(None, torch.rand(1, 3, 8, 8), clip=clip(forward, residual), pair=(1, 0)), forward)
    half = teacher(None, torch.rand(1, 3, 4, 4), clip=clip(forward, residual), pair=(1, 0))
    assert half.shape == (1, 2, 4, 4) and torch.allclose(half, 0.5 * F.interpolate(forward, size=(4, 4),
                                                                                   mode="bilinear"))


def test_ground_truth_needs_consecutive_frames_with_flow():
    teacher = build("flow_teachers", "ground_truth", {})
    c = clip(torch.rand(1, 2, 8, 8), torch.rand(1, 2, 8, 8), ids=(3, 5))
    with pytest.raises(DataError, match="needs consecutive frames, got frame-id gaps"):
        teacher(None, torch.rand(1, 3, 8, 8), clip=c, pair=(0, 1))
    c.flow = None
    with pytest.raises(DataError, match="needs clips with ground-truth flow"):
        teacher(None, torch.rand(1, 3, 8, 8), clip=c, pair=(0, 1))


def test_raft_loads_a_local_file_and_stays_frozen(tmp_path):
    with pytest.raises(CheckpointError, match=r"RAFT weights file '.*raft.pth' does not exist; download raft_small's "
                                              r"weights once from https://"):
        build("flow_teachers", "raft", {"model": "raft_small", "weights": tmp_path / "raft.pth"})
    torch.manual_seed(0)
    torch.save(raft_small(weights=None).state_dict(), tmp_path / "raft.pth")
    teacher = build("flow_teachers", "raft", {"model": "raft_small", "weights": tmp_path / "raft.pth",
                                             "iterations": 2})
    teacher.train()
    assert not teacher.training and not any(p.requires_grad for p in teacher.parameters())
    flow = teacher(torch.rand(1, 3, 130, 126), torch.rand(1, 3, 130, 126))  # padded to a multiple of 8 inside
    assert flow.shape == (1, 2, 130, 126) and torch.isfinite(flow).all()
    torch.save([1, 2], tmp_path / "list.pth")
    for content in (b"not a state dict", b""):  # garbage, empty
        (tmp_path / "bad.pth").write_bytes(content)
        with pytest.raises(CheckpointError, match=r"is not a raft_small state dict: it cannot be read as a torch "
                                                  rf"file of tensors \({len(content)} bytes: cut short or of another "
                                                  r"kind\); download it again from https://"):
            build("flow_teachers", "raft", {"model": "raft_small", "weights": tmp_path / "bad.pth"})
    with pytest.raises(CheckpointError, match="is not a raft_small state dict: .*state_dict"):  # a list, no dict
        build("flow_teachers", "raft", {"model": "raft_small", "weights": tmp_path / "list.pth"})
