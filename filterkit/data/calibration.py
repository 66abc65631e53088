"""Camera intrinsics: checked, built, and read from camera JSON files and KITTI calibration files.

Every reader raises :class:`filterkit.errors.DataError` naming the file or field the intrinsics came from.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from filterkit.data.io import read_bytes, read_json
from filterkit.errors import DataError


def check_intrinsics(K: Tensor, source: object) -> Tensor:
    """``K`` if it is a pinhole camera matrix: finite, upper triangular, ``fx, fy > 0``, last row ``[0, 0, 1]``
    (a skew ``K[0, 1]`` is allowed: the warps use the whole matrix).

    Raises:
        DataError: it is not (the message names ``source``, the file or field it came from).
    """
    finite = bool(torch.isfinite(K).all())
    if not finite or K[0, 0] <= 0 or K[1, 1] <= 0 or K[1, 0] != 0 or K[2].tolist() != [0.0, 0.0, 1.0]:
        raise DataError(f"intrinsics must be finite and upper triangular with fx, fy > 0 and a last row [0, 0, 1], "
                        f"got {K.tolist()}: {source}")
    return K


def check_principal_point(K: Tensor, size: tuple[int, int], source: object) -> Tensor:
    """``K`` if its principal point ``(cx, cy)`` lies within a frame's size of frames of ``size`` ``(H, W)``
    (``-W <= cx <= 2 W``, ``-H <= cy <= 2 H``: a crop may put it outside the frame, but not that far). Intrinsics of
    another size, the full-resolution camera's for downsampled frames, put it farther.

    Raises:
        DataError: they do (the message names ``source``).
    """
    (H, W), cx, cy = size, float(K[0, 2]), float(K[1, 2])
    if not (-W <= cx <= 2 * W and -H <= cy <= 2 * H):
        raise DataError(f"the principal point ({cx:g}, {cy:g}) of the intrinsics lies more than a frame away from the "
                        f"{H}x{W} frames: they must be in pixels of the frames as stored (for frames resized from "
                        f"H0 x W0, scale fx and cx by W / W0, fy and cy by H / H0): {source}")
    return K


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> Tensor:
    """The pinhole intrinsics ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` as a ``(3, 3)`` float32 tensor (pixels)."""
    return torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float32)


def read_camera_json(path: Path) -> Tensor:
    """Reads pinhole intrinsics from a camera JSON file.

    Two layouts are understood: Cityscapes' ``{"intrinsic": {"fx", "fy", "u0", "v0"}, "extrinsic": ...}`` and
    filterkit's ``{"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], ...}`` (the format ``filterkit synth`` writes).

    Args:
        path: the JSON file.

    Returns:
        ``(3, 3)`` float32 intrinsics in pixels of the images the file belongs to.

    Raises:
        DataError: the file is missing, is not JSON, or has neither layout (the message names the field).
    """
    data = read_json(path, "camera file")
    if isinstance(data, dict) and "K" in data:
        K = torch.tensor(data["K"], dtype=torch.float32) if _is_3x3(data["K"]) else None
        if K is None:
            raise DataError(f"camera file field 'K' must be a 3x3 matrix of numbers: {path}")
        return check_intrinsics(K, path)
    intrinsic = data.get("intrinsic") if isinstance(data, dict) else None
    if not isinstance(intrinsic, dict):
        raise DataError(f"camera file has neither 'intrinsic' {{fx, fy, u0, v0}} nor 'K' (3x3): {path}")
    missing = [k for k in ("fx", "fy", "u0", "v0") if not _is_number(intrinsic.get(k))]
    if missing:
        raise DataError(f"camera file field 'intrinsic' lacks numeric {', '.join(missing)}: {path}")
    return check_intrinsics(intrinsics_matrix(intrinsic["fx"], intrinsic["fy"], intrinsic["u0"], intrinsic["v0"]), path)


def _is_number(value: object) -> bool:
    """An int or float of JSON, not a boolean (which Python counts as an int)."""
    return isinstance(value, int | float) and not isinstance(value, bool)


def _is_3x3(value: object) -> bool:
    return (
        isinstance(value, list)
        and len(value) == 3
        and all(isinstance(row, list) and len(row) == 3 for row in value)
        and all(_is_number(v) for row in value for v in row)
    )


def read_kitti_intrinsics(calib_path: Path, camera: int = 2) -> Tensor:
    """Reads the rectified intrinsics of one KITTI raw camera from ``calib_cam_to_cam.txt``.

    The rectified projection matrix ``P_rect_0{camera}`` (3x4, Geiger et al., "Vision meets Robotics: The KITTI
    Dataset", IJRR 2013) gives ``fx = P[0, 0]``, ``fy = P[1, 1]``, ``cx = P[0, 2]``, ``cy = P[1, 2]`` for the
    rectified images of ``image_0{camera}/data``; its fourth column (the stereo baseline) is not needed.

    Args:
        calib_path: the ``calib_cam_to_cam.txt`` of a recording day.
        camera: camera index, 0..3 (2 is the left colour camera).

    Returns:
        ``(3, 3)`` float32 intrinsics in pixels of the rectified images.

    Raises:
        DataError: the file is missing or has no well-formed ``P_rect_0{camera}`` line.
    """
    key = f"P_rect_{camera:02d}"
    text = read_bytes(calib_path, "KITTI calibration file").decode("utf-8", errors="replace")
    match = re.search(rf"^{key}:(.*)$", text, flags=re.MULTILINE)
    try:
        P = np.array(match.group(1).split(), dtype=np.float64).reshape(3, 4) if match else None
    except ValueError:
        P = None
    if P is None:
        raise DataError(f"KITTI calibration file has no line '{key}: <12 numbers>': {calib_path}")
    return check_intrinsics(intrinsics_matrix(P[0, 0], P[1, 1], P[0, 2], P[1, 2]), calib_path)
