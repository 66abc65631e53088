"""Predict steps with known depth, motion and flow: the state moves as the geometry says."""

from __future__ import annotations

from types import SimpleNamespace

import torch

from filterkit.filter.predict import Prediction
from filterkit.filter.state import Depth, EgoMotion, Features, FilterState
from filterkit.geometry import pose_vec_to_mat
from filterkit.registry import build

K = torch.tensor([[[10.0, 0.0, 3.5], [0.0, 10.0, 3.5], [0.0, 0.0, 1.0]]])


class KnownWorld:
    """A stand-in filter whose depth, ego-motion and flow are given; records what the steps asked for."""

    stride, min_depth, max_depth = 8, 0.1, 100.0

    def __init__(self, depth=5.0, vec=(0.0,) * 6, flow=(0.0, 0.0), reads_pixels=False, flow_grid=(8, 8)):
        self.depth, self.vec, self.flow, self.calls = depth, torch.tensor([vec]), flow, []
        self.residual_flow_decoder, self.flow_grid = SimpleNamespace(reads_pixels=reads_pixels), flow_grid

    def estimate_depth(self, scene, features, strides=None):
        (stride,) = strides
        self.calls.append(("depth", stride))
        # 1/D = 1/D_min + (1/D_max - 1/D_min) sigma, at H/stride x W/stride of a stride-8 state
        sigma = (1 / self.min_depth - 1 / self.depth) / (1 / self.min_depth - 1 / self.max_depth)
        size = [n * 8 // stride for n in scene.shape[-2:]]
        disp = torch.full((scene.shape[0], 1, *size), sigma)
        return Depth({stride: disp}, {stride: torch.full_like(disp, self.depth)})

    def estimate_ego_motion(self, previous, current, camera_state=None):
        self.calls.append(("ego", camera_state))
        return EgoMotion(self.vec, pose_vec_to_mat(self.vec), torch.ones(1, 3, 8, 8))

    def estimate_residual_flow(self, source, target):
        self.calls.append(("flow", source, target))
        return torch.tensor(self.flow).view(1, 2, 1, 1).expand(1, 2, *self.flow_grid).clone()


def prediction() -> Prediction:
    s, h_prev, h = (torch.rand(1, 4, 8, 8, generator=torch.Generator().manual_seed(i)) for i in range(3))
    return Prediction(FilterState(s, Features(h_prev), None), Features(h), K, s, None)


def test_ego_step_forward_warps_the_state_by_the_camera_motion():
    world, p = KnownWorld(depth=5.0, vec=(-1.0, 0, 0, 0, 0, 0)), prediction()  # 1 m right at 5 m: 2 px left
    result = build("predict_steps", "ego", {})(world, p)
    assert world.calls[0] == ("depth", 8)  # the state-stride depth only
    assert torch.allclose(result.scene[..., :6], p.scene[..., 2:], atol=1e-4)
    assert result.intermediates["ego_valid"][0, 0, 0].tolist() == [1.0] * 6 + [0.0] * 2
    assert torch.equal(result.intermediates["ego_warped"], result.scene)
    assert torch.equal(result.camera, torch.ones(1, 3, 8, 8))  # c_t of the ego-motion filter
    assert result.intermediates["pose"][0, 0, 3] == -1.0
    assert torch.allclose(result.intermediates["depth"], torch.tensor(5.0), rtol=1e-4)


def test_ego_step_can_pool_a_finer_depth_level():
    world, p = KnownWorld(depth=5.0, vec=(-1.0, 0, 0, 0, 0, 0)), prediction()
    result = build("predict_steps", "ego", {"depth_stride": 1})(world, p)
    assert world.calls[0] == ("depth", 1)
    assert result.intermediates["depth"].shape == (1, 1, 8, 8)
    assert torch.allclose(result.intermediates["depth"], torch.tensor(5.0), rtol=1e-4)
    assert torch.allclose(result.scene[..., :6], p.scene[..., 2:], atol=1e-4)


def test_object_step_backward_warps_by_the_residual_flow():
    world, p = KnownWorld(flow=(1.0, 0.0)), prediction()
    result = build("predict_steps", "object", {})(world, p)
    assert world.calls == [("flow", p.scene, p.features.h)]  # D_flow(s_ego, h_t)
    assert torch.allclose(result.scene[..., :-1], p.scene[..., 1:])  # sampled at p + (1, 0)
    assert result.intermediates["object_valid"][0, 0, 0].tolist() == [1.0] * 7 + [0.0]
    assert result.camera is None


def test_flow_step_compares_the_previous_and_current_features():
    world, p = KnownWorld(flow=(0.0, -1.0)), prediction()
    result = build("predict_steps", "flow", {})(world, p)
    assert world.calls == [("flow", p.previous.features.h, p.features.h)]  # D_flow(h_{t-1}, h_t), no geometry
    assert torch.allclose(result.scene[..., 1:, :], p.scene[..., :-1, :])
    assert set(result.intermediates) == {"residual_flow", "object_warped", "object_valid"}


def test_steps_declare_what_they_need():
    needs = {name: build("predict_steps", name, {}).requires for name in ("ego", "object", "flow")}
    assert needs == {"ego": ("depth_decoder", "pose_head"), "object": ("residual_flow_decoder",),
                     "flow": ("residual_flow_decoder",)}


def test_a_flow_head_that_reads_pixels_compares_the_moved_previous_frame_with_the_current_one():
    frames = [torch.rand(1, 3, 32, 32, generator=torch.Generator().manual_seed(i)) for i in (3, 4)]
    p = prediction()
    p.previous.features.image, p.features.image = frames
    world = KnownWorld(depth=5.0, vec=(-1.0, 0, 0, 0, 0, 0), flow=(2.0, 0.0), reads_pixels=True, flow_grid=(4, 4))
    ego = build("predict_steps", "ego", {"depth_stride": 8})(world, p)
    after_ego = Prediction(p.previous, p.features, K, ego.scene, ego.camera, (ego.move,))
    result = build("predict_steps", "object", {})(world, after_ego)
    ((_, source, target),) = [c for c in world.calls if c[0] == "flow"]
    # 1 m right at 5 m is 2 px of the 8x8 state grid, 8 px of the 32x32 frame: x^_t is x_{t-1} moved 8 px left
    assert torch.equal(target, frames[1]) and torch.allclose(source[..., :24], frames[0][..., 8:], atol=1e-4)
    # reported on the head's 4x4 grid; its 2 px are 4 px of the state's: sampled 4 columns to the right
    flow = result.intermediates["residual_flow"]
    assert torch.equal(flow, torch.tensor([2.0, 0.0]).view(1, 2, 1, 1).expand(1, 2, 4, 4))
    assert torch.allclose(result.scene[..., :4], ego.scene[..., 4:])
    flow_only = build("predict_steps", "flow", {})(world, p)  # nothing moved the frame before it: x_{t-1} itself
    assert torch.equal(world.calls[-1][1], frames[0]) and flow_only.scene.shape == p.scene.shape
