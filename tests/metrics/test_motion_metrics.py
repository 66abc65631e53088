"""Relative pose error and flow EPE on analytic trajectories and flows."""

import math

import pytest
import torch

from filterkit.geometry import euler_to_rotation
from filterkit.metrics import FlowEPE, RelativePoseError, pose_errors, relative_poses, trivial_poses
from filterkit.metrics.motion import rotation_angle_deg, translation_error_parts


def pose(t=(0.0, 0.0, 0.0), yaw_deg: float = 0.0) -> torch.Tensor:
    T = torch.eye(4)
    T[:3, :3] = euler_to_rotation(torch.tensor([[0.0, math.radians(yaw_deg), 0.0]]))[0]
    T[:3, 3] = torch.tensor(t)
    return T


def test_relative_poses_of_a_camera_driving_forward():
    cam_to_world = torch.stack([pose((0.0, 0.0, float(z))) for z in (0, 1, 3)])[None]
    rel = relative_poses(cam_to_world)
    # a static point 1 m ahead of camera 0 is 0 m / -2 m ahead of the next cameras: X_t = X_{t-1} - dz
    assert rel.shape == (1, 2, 4, 4)
    assert torch.allclose(rel[0, :, :3, 3], torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.0, -2.0]]))
    assert torch.allclose(rel[0, :, :3, :3], torch.eye(3).expand(2, 3, 3))


def test_relative_poses_of_a_turning_camera():
    rel = relative_poses(torch.stack([pose(yaw_deg=0.0), pose(yaw_deg=30.0)])[None])
    assert rotation_angle_deg(rel[0, 0, :3, :3]).item() == pytest.approx(30.0, abs=1e-4)


def test_translation_error_is_scale_aligned_per_clip():
    gt = torch.stack([pose((0.1, 0.0, 1.0), 5.0), pose((0.0, 0.0, 2.0), -3.0)])[None]
    pred = gt.clone()
    pred[..., :3, 3] *= 0.25  # right up to the monocular scale
    t_err, r_err = pose_errors(pred, gt)
    assert torch.allclose(t_err, torch.zeros(1, 2, dtype=torch.float64), atol=1e-6)
    assert torch.allclose(r_err, torch.zeros(1, 2, dtype=torch.float64), atol=1e-3)


def test_rotation_error_in_degrees():
    gt = torch.stack([pose((0.0, 0.0, 1.0), 10.0)])[None]
    _, r_err = pose_errors(torch.stack([pose((0.0, 0.0, 1.0))])[None], gt)
    assert r_err.item() == pytest.approx(10.0, abs=1e-4)


@pytest.mark.parametrize("angle", [1e-4, 0.01, 90.0, 179.0, 180.0])
def test_rotation_angle_is_exact_from_a_frames_error_to_a_half_turn(angle):
    """A rotation about a skew axis, in float64: acos((tr R - 1) / 2) would lose the small angles' digits."""
    axis = torch.tensor([1.0, 2.0, 2.0], dtype=torch.float64) / 3.0
    K = torch.tensor([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    theta = math.radians(angle)
    R = torch.eye(3, dtype=torch.float64) + math.sin(theta) * K + (1.0 - math.cos(theta)) * K @ K  # Rodrigues
    assert rotation_angle_deg(R).item() == pytest.approx(angle, rel=1e-9)


def test_trivial_baseline_on_a_turning_clip_by_hand():
    gt = torch.stack([pose((0.0, 0.0, 1.0), 4.0), pose((0.0, 0.0, 3.0), -8.0)])[None]
    meter = RelativePoseError()
    meter.update(trivial_poses(gt), gt)
    result = meter.compute()
    # the forward unit translation is scaled to the mean forward motion, 2 m: 1 m off for both pairs
    assert result["t_err"] == pytest.approx(1.0)
    assert result["r_err"] == pytest.approx(6.0, abs=1e-4)  # identity rotation misses 4 and 8 degrees
    assert result["pairs"] == 2


def test_the_trivial_motion_follows_each_clips_direction_of_travel():
    # a camera driving forward 1 m then 3 m moves the scene back: t_z = -1, -3 (relative_poses' convention)
    forward = relative_poses(torch.stack([pose((0.0, 0.0, z)) for z in (0.0, 1.0, 4.0)])[None])
    assert forward[0, :, 2, 3].tolist() == [-1.0, -3.0]
    backward = forward.clone()
    backward[..., :3, 3] *= -1.0
    for gt in (forward, backward):
        t_err, _ = pose_errors(trivial_poses(gt), gt)
        assert t_err[0].tolist() == pytest.approx([1.0, 1.0])  # the mean motion, 2 m, both ways


def test_scale_is_aligned_per_clip_not_per_batch():
    gt = torch.stack([torch.stack([pose((0.0, 0.0, 1.0))]), torch.stack([pose((0.0, 0.0, 10.0))])])
    pred = torch.stack([torch.stack([pose((0.0, 0.0, 1.0))]), torch.stack([pose((0.0, 0.0, 1.0))])])
    t_err, _ = pose_errors(pred, gt)
    assert torch.allclose(t_err, torch.zeros(2, 1, dtype=torch.float64))


def test_translations_pointing_backwards_score_as_no_motion():
    # forward at 1 and 3 m; predicted backwards: a negative scale would turn them round and score them 0
    gt = torch.stack([pose((0.0, 0.0, 1.0)), pose((0.0, 0.0, 3.0))])[None]
    pred = gt.clone()
    pred[..., :3, 3] *= -0.5
    t_err, _ = pose_errors(pred, gt)
    assert t_err[0].tolist() == pytest.approx([1.0, 3.0])  # s = 0: the whole true motion is the error


def test_translation_error_parts_of_a_constant_speed_guess():
    # forward at 1, 2, 3 m: the trivial guess has the right direction, and its whole error is the speed's
    gt = torch.stack([pose((0.0, 0.0, z)) for z in (1.0, 2.0, 3.0)])[None]
    parts = translation_error_parts(trivial_poses(gt), gt)
    assert torch.allclose(parts["direction"], torch.zeros(1, 3, dtype=torch.float64), atol=1e-9)
    assert torch.allclose(parts["speed"], pose_errors(trivial_poses(gt), gt)[0])
    assert parts["speed"][0].tolist() == pytest.approx([1.0, 0.0, 1.0])  # scaled to the mean, 2 m
    assert parts["speed_spread"].item() == pytest.approx(0.0, abs=1e-12)


def test_translation_error_parts_of_a_wrong_direction_at_the_right_speed():
    gt = torch.stack([pose((0.0, 0.0, z)) for z in (1.0, 2.0, 3.0)])[None]
    pred = gt.clone()
    pred[0, :, :3, 3] *= 0.5  # the monocular scale is free
    pred[0, 1, :3, 3] = torch.tensor([0.0, 1.0, 0.0])  # the second pair goes up, not ahead, at its speed
    parts = translation_error_parts(pred, gt)
    assert torch.allclose(parts["speed"], torch.zeros(1, 3, dtype=torch.float64), atol=1e-9)
    assert parts["speed_corr"].item() == pytest.approx(1.0)
    assert parts["speed_spread"].item() == pytest.approx(0.5)  # lengths 0.5, 1, 1.5: std 0.5, mean 1
    # lengths scaled to the truth: (0, 0, 1), (0, 2, 0), (0, 0, 3), aligned by s = 10 / 14
    s = 10 / 14
    expected = [1 - s, math.hypot(2 * s, 2.0), 3 - 3 * s]
    assert parts["direction"][0].tolist() == pytest.approx(expected)


def test_translation_error_parts_of_a_speed_that_runs_against_the_truth():
    gt = torch.stack([pose((0.0, 0.0, z)) for z in (1.0, 2.0, 3.0)])[None]
    pred = torch.stack([pose((0.0, 0.0, z)) for z in (3.0, 2.0, 1.0)])[None]
    assert translation_error_parts(pred, gt)["speed_corr"].item() == pytest.approx(-1.0)


def test_translation_error_parts_need_two_pairs():
    gt = torch.stack([pose((0.0, 0.0, 1.0))])[None]
    with pytest.raises(ValueError, match="at least 2 frame pairs"):
        translation_error_parts(gt, gt)


def test_flow_epe_on_moving_and_static_pixels():
    gt = torch.zeros(1, 2, 2, 2)
    gt[0, :, 0, 0] = torch.tensor([3.0, 4.0])  # one moving pixel, 5 px
    pred = torch.zeros_like(gt)
    pred[0, 0, 1, 1] = 1.0  # one static pixel predicted to move 1 px
    moving = torch.zeros(1, 1, 2, 2, dtype=torch.bool)
    moving[0, 0, 0, 0] = True
    meter = FlowEPE()
    meter.update(pred, gt, moving)
    result = meter.compute()
    assert (result["epe_moving"], result["epe_static"], result["epe"]) == (5.0, pytest.approx(1 / 3), 1.5)
    valid = torch.ones_like(moving)
    valid[0, 0, 1, 1] = False
    meter.reset()
    meter.update(pred, gt, moving, valid)
    assert meter.compute()["epe_static"] == 0.0 and meter.compute()["static_pixels"] == 2
    with pytest.raises(ValueError, match="valid: expected shape"):
        meter.update(pred, gt, moving, valid[:, 0])  # (B, H, W) would broadcast against (B, 1, H, W)


def test_empty_meters_are_nan():
    assert math.isnan(RelativePoseError().compute()["t_err"])
    assert math.isnan(FlowEPE().compute()["epe_moving"])
