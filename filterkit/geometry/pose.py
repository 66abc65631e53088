"""Rigid camera poses: 6-vectors, 4x4 matrices, inversion and composition.

A pose ``T_a_to_b`` of shape ``(B, 4, 4)`` maps a point's coordinates in camera ``a`` to camera ``b``:
``X_b = R X_a + t`` (``docs/geometry.md``). The ego-motion decoder of MCDS-VSS predicts it as a 6-vector
``[tx, ty, tz, rx, ry, rz]`` (metres, radians; paper, section "Scene Geometry and Ego-Motion"), whose rotation is
``R = Rz(rz) @ Ry(ry) @ Rx(rx)``, kornia's ``quaternion_from_euler`` convention (turning about the fixed camera
axes x, then y, then z). kornia calls ``rx, ry, rz`` roll, pitch and yaw, the names of a body whose z axis points
up; in the OpenCV camera frame (x right, y down, z forward) of a forward-looking camera ``rx`` is its pitch, ``ry``
its yaw (a turn of the car) and ``rz`` its roll.
"""

from __future__ import annotations

import torch
from kornia.geometry.conversions import euler_from_quaternion, rotation_matrix_to_quaternion

from filterkit.geometry.shapes import check_shape


def euler_to_rotation(angles: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``R = Rz(rz) @ Ry(ry) @ Rx(rx)`` from Euler angles.

    Written out in closed form rather than through kornia's ``quaternion_from_euler`` and
    ``quaternion_to_rotation_matrix``: one ``stack`` instead of two conversions; the tests check that both agree.

    Args:
        angles: ``(B, 3)`` angles ``[rx, ry, rz]`` in radians.

    Returns:
        ``(B, 3, 3)`` rotation matrices.

    Example:
        >>> R = euler_to_rotation(torch.tensor([[0.0, 0.0, torch.pi / 2]]))  # a quarter turn about z: x -> y
        >>> (R[0] @ torch.tensor([1.0, 0.0, 0.0])).round().abs()
        tensor([0., 1., 0.])
    """
    check_shape("angles", angles, "B 3")
    cx, cy, cz = angles.cos().unbind(-1)
    sx, sy, sz = angles.sin().unbind(-1)
    rows = (
        cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx,
        sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx,
        -sy, cy * sx, cy * cx,
    )  # fmt: skip
    return torch.stack(rows, dim=-1).view(-1, 3, 3)


def rotation_to_euler(R: torch.Tensor) -> torch.Tensor:
    """Euler angles ``[rx, ry, rz]`` of rotation matrices, the inverse of :func:`euler_to_rotation`.

    Uses kornia (``rotation_matrix_to_quaternion`` then ``euler_from_quaternion``), which handles gimbal lock
    (``|ry| = pi/2``) with finite gradients. ``rx, rz`` are in ``[-pi, pi]`` and ``ry`` in ``[-pi/2, pi/2]``.

    Args:
        R: ``(B, 3, 3)`` rotation matrices.

    Returns:
        ``(B, 3)`` angles in radians.
    """
    check_shape("R", R, "B 3 3")
    rx, ry, rz = euler_from_quaternion(*rotation_matrix_to_quaternion(R).unbind(-1))
    return torch.stack((rx, ry, rz), dim=-1)


def pose_vec_to_mat(vec: torch.Tensor) -> torch.Tensor:
    """4x4 pose ``T_a_to_b`` from the 6-vector ``[tx, ty, tz, rx, ry, rz]``.

    Args:
        vec: ``(B, 6)`` translation in metres then Euler angles in radians (see :func:`euler_to_rotation`).

    Returns:
        ``(B, 4, 4)`` matrices ``[[R, t], [0, 1]]``, so that ``X_b = R X_a + t``.

    Example:
        >>> pose_vec_to_mat(torch.tensor([[1.0, 2.0, 3.0, 0.0, 0.0, 0.0]]))[0, :3, 3]
        tensor([1., 2., 3.])
    """
    check_shape("vec", vec, "B 6")
    R = euler_to_rotation(vec[:, 3:])
    top = torch.cat((R, vec[:, :3, None]), dim=2)
    bottom = vec.new_tensor([0.0, 0.0, 0.0, 1.0]).expand(vec.shape[0], 1, 4)
    return torch.cat((top, bottom), dim=1)


def vehicle_pose_vec(motion: torch.Tensor) -> torch.Tensor:
    """The 6-vector of ``T_{t-1 -> t}`` of a camera on a vehicle that does not skid, from all of it but ``tx``.

    Such a vehicle moves along the chord of its turn: the centre of camera ``t``, seen from camera ``t-1``, lies
    straight ahead turned by half the yaw. With ``X_t = R X_{t-1} + t`` and ``ry`` the yaw of ``R`` (about the
    camera's y axis), the sideways motion follows from the forward one, ``tx = tz tan(ry / 2)``; the vertical
    motion ``ty`` stays free (a camera pitched on its mount, the road's slope, bumps).

    Args:
        motion: ``(B, 5)`` ``[ty, tz, rx, ry, rz]``, metres and radians.

    Returns:
        ``(B, 6)`` ``[tx, ty, tz, rx, ry, rz]`` (:func:`pose_vec_to_mat`).

    Example:
        >>> vec = vehicle_pose_vec(torch.tensor([[0.0, -1.0, 0.0, torch.pi / 2, 0.0]]))  # a quarter turn
        >>> vec[0, :3].tolist()  # the chord runs at 45 degrees
        [-1.0, 0.0, -1.0]
    """
    check_shape("motion", motion, "B 5")
    tx = motion[:, 1:2] * (motion[:, 3:4] / 2).tan()
    return torch.cat((tx, motion), dim=1)


def pose_mat_to_vec(T: torch.Tensor) -> torch.Tensor:
    """6-vector ``[tx, ty, tz, rx, ry, rz]`` of a 4x4 pose, the inverse of :func:`pose_vec_to_mat`.

    Args:
        T: ``(B, 4, 4)`` rigid transforms.

    Returns:
        ``(B, 6)`` translation then Euler angles (see :func:`rotation_to_euler` for their ranges).
    """
    check_shape("T", T, "B 4 4")
    return torch.cat((T[:, :3, 3], rotation_to_euler(T[:, :3, :3])), dim=1)


def invert_pose(T: torch.Tensor) -> torch.Tensor:
    """Inverse of a rigid transform: ``T_a_to_b -> T_b_to_a = [[R^T, -R^T t], [0, 1]]``.

    Exact for rigid transforms and cheaper and better conditioned than ``torch.linalg.inv``.

    Args:
        T: ``(B, 4, 4)`` rigid transforms.

    Returns:
        ``(B, 4, 4)`` inverse transforms.
    """
    check_shape("T", T, "B 4 4")
    R_t = T[:, :3, :3].transpose(1, 2)
    top = torch.cat((R_t, -R_t @ T[:, :3, 3:]), dim=2)
    return torch.cat((top, T[:, 3:]), dim=1)


def compose(T_a_to_b: torch.Tensor, T_b_to_c: torch.Tensor) -> torch.Tensor:
    """Chain two poses in the order a point travels: first ``a -> b``, then ``b -> c``.

    The arguments follow the chain of frames, so the matrix product is in the reverse order:
    ``T_a_to_c = T_b_to_c @ T_a_to_b``.

    Args:
        T_a_to_b: ``(B, 4, 4)`` pose from camera a to camera b.
        T_b_to_c: ``(B, 4, 4)`` pose from camera b to camera c.

    Returns:
        ``(B, 4, 4)`` pose ``T_a_to_c``.
    """
    check_shape("T_a_to_b", T_a_to_b, "B 4 4")
    check_shape("T_b_to_c", T_b_to_c, "B 4 4")
    return T_b_to_c @ T_a_to_b
