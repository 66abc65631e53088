"""Poses: Euler conversions (against kornia), inversion and composition, the motion of a camera on a car."""

import math

import pytest
import torch
from kornia.geometry.conversions import quaternion_from_euler, quaternion_to_rotation_matrix

from filterkit.geometry import (
    compose,
    euler_to_rotation,
    invert_pose,
    pose_mat_to_vec,
    pose_vec_to_mat,
    rotation_to_euler,
    vehicle_pose_vec,
)


def random_vec(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    vec = (torch.rand(n, 6, generator=g, dtype=torch.float64) - 0.5) * 2
    vec[:, 3:] *= torch.tensor([math.pi, 1.4, math.pi], dtype=torch.float64)  # |ry| < 0.7 pi/2: no gimbal lock
    return vec


def test_rotation_order_is_rz_ry_rx_as_kornia():
    angles = random_vec(16)[:, 3:]
    q = torch.stack(quaternion_from_euler(*angles.unbind(-1)), dim=-1)
    torch.testing.assert_close(euler_to_rotation(angles), quaternion_to_rotation_matrix(q), atol=1e-12, rtol=0)
    rx, ry, rz = (euler_to_rotation(torch.eye(3, dtype=torch.float64)[i : i + 1] * 0.3)[0] for i in range(3))
    torch.testing.assert_close(euler_to_rotation(torch.tensor([[0.3, 0.3, 0.3]], dtype=torch.float64))[0], rz @ ry @ rx)


def test_quarter_turn_about_z_maps_x_to_y():
    R = euler_to_rotation(torch.tensor([[0.0, 0.0, math.pi / 2]], dtype=torch.float64))[0]
    torch.testing.assert_close(
        R @ torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64),
        torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64),
        atol=1e-15,
        rtol=0,
    )


def test_pose_vec_to_mat_layout_and_rigidity():
    vec = random_vec(8)
    T = pose_vec_to_mat(vec)
    assert T.shape == (8, 4, 4)
    torch.testing.assert_close(T[:, :3, 3], vec[:, :3])
    torch.testing.assert_close(T[:, 3], torch.tensor([0.0, 0, 0, 1], dtype=torch.float64).expand(8, 4))
    R = T[:, :3, :3]
    torch.testing.assert_close(R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(8, 3, 3))
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(8, dtype=torch.float64))


def test_pose_round_trip():
    vec = random_vec(32, seed=1)
    torch.testing.assert_close(pose_mat_to_vec(pose_vec_to_mat(vec)), vec, atol=1e-10, rtol=0)
    T = pose_vec_to_mat(vec)
    torch.testing.assert_close(pose_vec_to_mat(pose_mat_to_vec(T)), T, atol=1e-10, rtol=0)


def test_rotation_to_euler_at_gimbal_lock_reproduces_the_rotation():
    R = euler_to_rotation(torch.tensor([[0.4, math.pi / 2, -0.3]], dtype=torch.float64))
    torch.testing.assert_close(euler_to_rotation(rotation_to_euler(R)), R, atol=1e-7, rtol=0)


def test_invert_pose_matches_matrix_inverse():
    T = pose_vec_to_mat(random_vec(8, seed=2))
    torch.testing.assert_close(invert_pose(T), torch.linalg.inv(T), atol=1e-12, rtol=0)
    torch.testing.assert_close(invert_pose(T) @ T, torch.eye(4, dtype=torch.float64).expand(8, 4, 4))


def test_compose_follows_the_chain_of_frames():
    T_ab, T_bc = pose_vec_to_mat(random_vec(4, seed=3)), pose_vec_to_mat(random_vec(4, seed=4))
    X_a = torch.tensor([1.0, -2.0, 5.0, 1.0], dtype=torch.float64).expand(4, 4)[..., None]
    torch.testing.assert_close(compose(T_ab, T_bc) @ X_a, T_bc @ (T_ab @ X_a))
    assert not torch.allclose(compose(T_ab, T_bc), compose(T_bc, T_ab))
    torch.testing.assert_close(compose(T_ab, invert_pose(T_ab)), torch.eye(4, dtype=torch.float64).expand(4, 4, 4))


def camera_on_a_circle(heading: torch.Tensor, radius: float, pitch: float = 0.0) -> torch.Tensor:
    """``(N, 4, 4)`` camera-to-world poses of a camera on a car driving a circle (OpenCV axes, turning about y),
    pitched by ``pitch`` on its mount: position ``r (1 - cos a, 0, sin a)``, heading ``Ry(a) e_z``, its tangent."""
    zero = torch.zeros_like(heading)
    Ry = euler_to_rotation(torch.stack((zero, heading, zero), dim=-1))
    Rx = euler_to_rotation(torch.tensor([[pitch, 0.0, 0.0]], dtype=heading.dtype))
    P = torch.eye(4, dtype=heading.dtype).repeat(len(heading), 1, 1)
    P[:, :3, :3] = Ry @ Rx
    P[:, :3, 3] = radius * torch.stack((1 - heading.cos(), zero, heading.sin()), dim=-1)
    return P


@pytest.mark.parametrize("radius", [8.0, -30.0, 500.0])  # right and left turns
def test_vehicle_pose_vec_is_the_chord_of_a_turn(radius):
    P = camera_on_a_circle(torch.linspace(0.0, 0.6, 7, dtype=torch.float64), radius)  # 0.1 rad per step
    T = compose(P[:-1], invert_pose(P[1:]))  # T_{t-1 -> t}: camera t-1 to the world to camera t
    vec = pose_mat_to_vec(T)
    assert (vec[:, 0].abs() > 0.04 * vec[:, 2].abs()).all()  # the car does move sideways in its camera
    torch.testing.assert_close(vehicle_pose_vec(vec[:, 1:]), vec, atol=1e-12, rtol=0)


def test_vehicle_pose_vec_of_a_pitched_camera_is_close():
    """A camera pitched down by 5 degrees on its mount: ``tx`` within 1% (0.76%, about ``2 (1 - cos 5 deg)``)."""
    P = camera_on_a_circle(torch.linspace(0.0, 0.3, 4, dtype=torch.float64), 6.0, pitch=-math.radians(5))
    vec = pose_mat_to_vec(compose(P[:-1], invert_pose(P[1:])))
    error = (vehicle_pose_vec(vec[:, 1:])[:, 0] - vec[:, 0]).abs() / vec[:, 0].abs()
    assert 0.005 < error.max() < 0.01


def test_vehicle_pose_vec_mirrors_with_the_scene():
    """Mirrored frames turn the other way (``F T F``: ``tx, ry, rz`` change sign); so does the derived ``tx``."""
    motion = random_vec(8)[:, 1:]
    mirrored = motion * torch.tensor([1.0, 1.0, 1.0, -1.0, -1.0], dtype=torch.float64)
    torch.testing.assert_close(vehicle_pose_vec(mirrored)[:, 0], -vehicle_pose_vec(motion)[:, 0])


def test_pose_vec_to_mat_gradcheck():
    vec = random_vec(2, seed=5).requires_grad_(True)
    assert torch.autograd.gradcheck(pose_vec_to_mat, (vec,))


@pytest.mark.parametrize(("fn", "arg", "name"), [
    (pose_vec_to_mat, torch.zeros(2, 7), "vec"),
    (pose_mat_to_vec, torch.zeros(2, 3, 4), "T"),
    (invert_pose, torch.zeros(4, 4), "T"),
    (euler_to_rotation, torch.zeros(3), "angles"),
])  # fmt: skip
def test_bad_shapes_name_the_argument(fn, arg, name):
    with pytest.raises(ValueError, match=rf"^{name}: expected shape"):
        fn(arg)
