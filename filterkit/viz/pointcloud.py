"""Coloured and semantic point clouds from a depth map and the intrinsics (paper, appendix "Point Clouds").

Every pixel is back-projected with its depth, ``X = depth * K^-1 [u, v, 1]`` (:func:`filterkit.geometry.backproject`,
OpenCV camera axes: x right, y down, z forward), and written with its colour (the image's for the RGB cloud, its
class colour for the semantic one) as a binary PLY that MeshLab, CloudCompare or Open3D read.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from torch import Tensor

from filterkit.geometry import backproject


def point_cloud(depth: Tensor, K: Tensor, colors: np.ndarray, *, keep: np.ndarray | None = None,
                stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The 3D points of a depth map with one colour each.

    Args:
        depth: ``(1, H, W)`` depth (metres, or the unit of a self-supervised model's depth).
        K: ``(3, 3)`` intrinsics of ``depth``, pixels.
        colors: ``(H, W, 3)`` uint8 colour of each pixel.
        keep: ``(H, W)`` bool, the pixels to write (``filterkit infer`` leaves out those segmented as sky, whose
            depth says nothing); None writes all. Pixels at a depth that is not finite and positive never are.
        stride: keep every ``stride``-th pixel in each direction.

    Returns:
        ``points`` ``(N, 3)`` float32 camera coordinates (in the unit of ``depth``) and ``colors`` ``(N, 3)``
        uint8.

    Raises:
        ValueError: shapes do not fit.
    """
    if depth.dim() != 3 or depth.shape[0] != 1 or tuple(K.shape) != (3, 3):
        raise ValueError(f"expected depth (1, H, W) and K (3, 3), got {tuple(depth.shape)} and {tuple(K.shape)}")
    if colors.shape != (*depth.shape[1:], 3):
        raise ValueError(f"colors: expected shape {(*depth.shape[1:], 3)}, got {colors.shape}")
    if keep is not None and keep.shape != tuple(depth.shape[1:]):
        raise ValueError(f"keep: expected shape {tuple(depth.shape[1:])}, got {keep.shape}")
    points = backproject(depth[None].float(), K[None].float())[0].permute(1, 2, 0).detach().cpu().numpy()
    points, colors = points[::stride, ::stride].reshape(-1, 3), colors[::stride, ::stride].reshape(-1, 3)
    written = (points[:, 2] > 0) & np.isfinite(points).all(axis=1)
    if keep is not None:
        written &= keep[::stride, ::stride].reshape(-1)
    return points[written].astype(np.float32), colors[written].astype(np.uint8)


def write_ply(path: Path, points: np.ndarray, colors: np.ndarray) -> None:
    """Writes a binary little-endian PLY with ``x y z`` float32 and ``red green blue`` uint8 per vertex.

    Args:
        path: the ``.ply`` file (its folder must exist).
        points: ``(N, 3)`` float coordinates.
        colors: ``(N, 3)`` uint8 colours.
    """
    if points.ndim != 2 or points.shape[1] != 3 or colors.shape != points.shape:
        raise ValueError(f"expected points (N, 3) and colors (N, 3), got {points.shape} and {colors.shape}")
    vertex = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    data = np.empty(len(points), dtype=vertex)
    for i, axis in enumerate("xyz"):
        data[axis] = points[:, i]
    for i, channel in enumerate(("red", "green", "blue")):
        data[channel] = colors[:, i]
    header = "\n".join([
        "ply", "format binary_little_endian 1.0", f"element vertex {len(points)}",
        "property float x", "property float y", "property float z",
        "property uchar red", "property uchar green", "property uchar blue", "end_header",
    ]) + "\n"
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(data.tobytes())
