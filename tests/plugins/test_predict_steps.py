"""Predict steps with known depth, motion and flow: the state moves as the geometry says."""

from __future__ import annotations

import torch

from filterkit.filter.predict import Prediction
from filterkit.filter.state import Depth, EgoMotion, Features, FilterState
from filterkit.geometry import pose_vec_to_mat
from filterkit.registry import build

K = torch.tensor([[[10.0, 0.0, 3.5], [0.0, 10.0, 3.5], [0.0, 0.0, 1.0]]])


class KnownWorld:
    """A stand-in filter whose depth, ego-motion and flow are given; records what the steps asked for."""

    stride, min_depth, max_depth = 8, 0.1, 100.0

    def __init__(self, depth=5.0, vec=(0.0,) * 6, flow=(0.0, 0.0)):
        self.depth, self.vec, self.flow, self.calls = depth, torch.tensor([vec]), flow, []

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

    def estimate_residual_flow(self, source, h_cur):
        self.calls.append(("flow", source))
        return torch.tensor(self.flow).view(1, 2, 1, 1).expand(1, 2, 8, 8).clone()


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
    assert world.calls == [("flow", p.scene)]  # D_flow(s_ego, h_t)
    assert torch.allclose(result.scene[..., :-1], p.scene[..., 1:])  # sampled at p + (1, 0)
    assert result.intermediates["object_valid"][0, 0, 0].tolist() == [1.0] * 7 + [0.0]
    assert result.camera is None


def test_flow_step_compares_the_previous_and_current_features():
    world, p = KnownWorld(flow=(0.0, -1.0)), prediction()
    result = build("predict_steps", "flow", {})(world, p)
    assert world.calls == [("flow", p.previous.features.h)]  # D_flow(h_{t-1}, h_t), no geometry
    assert torch.allclose(result.scene[..., 1:, :], p.scene[..., :-1, :])
    assert set(result.intermediates) == {"residual_flow", "object_warped", "object_valid"}


def test_steps_declare_what_they_need():
    needs = {name: build("predict_steps", name, {}).requires for name in ("ego", "object", "flow")}
    assert needs == {"ego": ("depth_decoder", "pose_head"), "object": ("residual_flow_decoder",),
                     "flow": ("residual_flow_decoder",)}
