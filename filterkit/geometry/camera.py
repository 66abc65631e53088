"""Pinhole camera: intrinsics bookkeeping, backprojection of depth maps and projection of points.

Conventions (``docs/geometry.md``): OpenCV camera axes (x right, y down, z forward); pixel ``(u, v)`` is column
``u``, row ``v``, with integer pixel centres; ``K`` is ``(B, 3, 3)`` in pixels of the tensor it goes with, so a
resized, cropped or flipped image carries a rescaled, shifted or mirrored ``K``. Resolution is read from the
tensors at every call: nothing is fixed at construction time.
"""

from __future__ import annotations

import torch

from filterkit.geometry.shapes import check_same, check_shape


def scale_intrinsics(K: torch.Tensor, sx: float, sy: float) -> torch.Tensor:
    """Intrinsics of the image resized by ``(sx, sy)`` (new width = ``sx`` * old width).

    Follows the pixel-area model of ``F.interpolate(..., align_corners=False)``, ``cv2.resize`` and average
    pooling: pixel ``i`` covers ``[i - 0.5, i + 0.5]``, so ``u' = sx (u + 0.5) - 0.5``. A stride-8 feature map of
    an image has ``K' = scale_intrinsics(K, 1 / 8, 1 / 8)``.

    Args:
        K: ``(B, 3, 3)`` intrinsics.
        sx: horizontal scale factor.
        sy: vertical scale factor.

    Returns:
        ``(B, 3, 3)`` intrinsics with ``fx' = sx fx``, ``cx' = sx (cx + 0.5) - 0.5`` (and likewise in y).

    Example:
        >>> K = torch.tensor([[[100.0, 0.0, 63.5], [0.0, 100.0, 31.5], [0.0, 0.0, 1.0]]])
        >>> scale_intrinsics(K, 0.5, 0.5)[0]
        tensor([[50.0000,  0.0000, 31.5000],
                [ 0.0000, 50.0000, 15.5000],
                [ 0.0000,  0.0000,  1.0000]])
    """
    check_shape("K", K, "B 3 3")
    S = K.new_tensor([[sx, 0.0, 0.5 * (sx - 1.0)], [0.0, sy, 0.5 * (sy - 1.0)], [0.0, 0.0, 1.0]])
    return S @ K


def crop_intrinsics(K: torch.Tensor, x0: float, y0: float) -> torch.Tensor:
    """Intrinsics of the crop whose top-left pixel is column ``x0``, row ``y0`` of the image.

    Args:
        K: ``(B, 3, 3)`` intrinsics.
        x0: first column kept.
        y0: first row kept.

    Returns:
        ``(B, 3, 3)`` intrinsics with ``cx' = cx - x0``, ``cy' = cy - y0``.
    """
    check_shape("K", K, "B 3 3")
    S = K.new_tensor([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    return S @ K


def flip_intrinsics(K: torch.Tensor, W: int) -> torch.Tensor:
    """Intrinsics of the horizontally flipped image (``image.flip(-1)``) of width ``W``.

    The flipped image is what a camera with ``cx' = W - 1 - cx`` sees of the mirrored scene (``X -> -X``); poses
    between flipped frames are the mirrored poses ``F T F`` with ``F = diag(-1, 1, 1, 1)``.

    Args:
        K: ``(B, 3, 3)`` intrinsics.
        W: image width in pixels.

    Returns:
        ``(B, 3, 3)`` intrinsics with ``cx' = W - 1 - cx`` (and ``-skew``).
    """
    check_shape("K", K, "B 3 3")
    F = K.new_tensor([[-1.0, 0.0, W - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    return F @ K @ torch.diag(K.new_tensor([-1.0, 1.0, 1.0]))


def pixel_grid(H: int, W: int, like: torch.Tensor) -> torch.Tensor:
    """Homogeneous pixel coordinates ``[u, v, 1]`` of an ``H x W`` image.

    Args:
        H: height.
        W: width.
        like: tensor whose dtype and device the grid takes.

    Returns:
        ``(3, H * W)`` coordinates, row-major (pixel ``v * W + u``).
    """
    v, u = torch.meshgrid(
        torch.arange(H, dtype=like.dtype, device=like.device),
        torch.arange(W, dtype=like.dtype, device=like.device),
        indexing="ij",
    )
    return torch.stack((u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)))


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Lift every pixel of a depth map to its 3D point in camera coordinates: ``X = depth * K^-1 [u, v, 1]``.

    Equals ``kornia.geometry.depth.depth_to_3d(depth, K)`` for intrinsics without skew (kornia reads only
    ``fx, fy, cx, cy``; tested); ours inverts the full ``K`` and computes the rays with one batched matmul in the
    channels-first layout, with no permute.

    Args:
        depth: ``(B, 1, H, W)`` depth (z, metres).
        K: ``(B, 3, 3)`` intrinsics of the depth map.

    Returns:
        ``(B, 3, H, W)`` points ``(X, Y, Z)``.

    Example:
        >>> K = torch.tensor([[[2.0, 0.0, 1.0], [0.0, 2.0, 1.0], [0.0, 0.0, 1.0]]])
        >>> backproject(torch.full((1, 1, 3, 3), 4.0), K)[0, :, 0, 2]
        tensor([ 2., -2.,  4.])
    """
    B, _, H, W = check_shape("depth", depth, "B 1 H W")
    check_shape("K", K, "B 3 3")
    check_same("batch size", depth=B, K=K.shape[0])
    rays = torch.linalg.inv(K) @ pixel_grid(H, W, depth)
    return rays.view(B, 3, H, W) * depth


def project(points: torch.Tensor, K: torch.Tensor, min_depth: float = 1e-3) -> tuple[torch.Tensor, torch.Tensor]:
    """Project camera-frame points to pixels: ``[u, v] = (K X)_{xy} / Z``.

    Equals ``kornia.geometry.camera.project_points`` for intrinsics without skew (tested), in the channels-first
    layout and with the full ``K``.

    Args:
        points: ``(B, 3, H, W)`` points in camera coordinates.
        K: ``(B, 3, 3)`` intrinsics of the target image.
        min_depth: ``Z`` is clamped to at least this in the division, so points behind the camera give finite
            pixels; mask them with the returned ``z``.

    Returns:
        ``pixels`` ``(B, 2, H, W)`` as ``(u, v)``, and ``z`` ``(B, 1, H, W)``, the unclamped depth ``Z``.
    """
    B, _, H, W = check_shape("points", points, "B 3 H W")
    check_shape("K", K, "B 3 3")
    check_same("batch size", points=B, K=K.shape[0])
    h = (K @ points.reshape(B, 3, H * W)).view(B, 3, H, W)
    z = points[:, 2:3]
    return h[:, :2] / h[:, 2:3].clamp(min=min_depth), z
