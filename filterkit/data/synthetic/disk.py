"""The on-disk format of synthetic sequences (``filterkit synth``): writing frames and reading them back."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch

from filterkit.data.calibration import check_intrinsics
from filterkit.data.io import decode_image, read_json
from filterkit.data.synthetic.sequence import Frames
from filterkit.errors import DataError

README = """\
filterkit synthetic scenes
==========================

Procedural driving scenes rendered by ray casting (filterkit.data.synthetic), with full ground truth.
Written by `filterkit synth`; read back by the dataset `synthetic` with `root: <this folder>`.

One folder per sequence, named by its scene seed (seven digits; seeds 0-999999 are the train split,
1000000-1999999 val, 2000000-2999999 test). Frame N of a sequence (six digits, from 000000) has:

  <seq>/rgb/NNNNNN.png            8-bit RGB camera image (with exposure/white-balance flicker, sensor noise,
                                  occasional motion blur)
  <seq>/semantic/NNNNNN.png       8-bit Cityscapes train ids (0 road ... 18 bicycle; 255 ignore)
  <seq>/instance/NNNNNN.png       16-bit instance ids: train_id * 1000 + k for person, rider, car, truck, bus,
                                  motorcycle, bicycle (k = 1, 2, ...); 0 elsewhere
  <seq>/moving/NNNNNN.png         8-bit mask of independently moving pixels (255 moving, 0 static)
  <seq>/depth/NNNNNN.npy          float32 H x W z-depth in metres (the sky is a sphere of radius 1000 m)
  <seq>/flow/NNNNNN.npy           float32 H x W x 2 forward optical flow from frame N to frame N+1, in pixels,
                                  (dx, dy): pixel (u, v) of frame N moves to (u + dx, v + dy) in frame N+1
  <seq>/residual_flow/NNNNNN.npy  float32 H x W x 2 part of the flow due to object motion alone:
                                  flow = rigid_flow(depth, inv(P[N+1]) @ P[N], K) + residual_flow
  <seq>/camera.json               {"K": 3x3 intrinsics in pixels of these images,
                                   "poses": one 4x4 camera-to-world matrix P[N] per frame}

Camera axes are OpenCV's (x right, y down, z forward); pixel (u, v) is column u, row v with integer pixel
centres. The world frame has y pointing down and the ground at y = 0. The last frame's flow goes to the frame
after it, which is not written.
"""

IMAGES = {"rgb": np.uint8, "semantic": np.uint8, "instance": np.uint16, "moving": np.uint8}
ARRAYS = ("depth", "flow", "residual_flow")


def frame_name(t: int) -> str:
    """File stem of frame ``t``."""
    return f"{t:06d}"


def write_frames(folder: Path, frames: Frames) -> None:
    """Writes every frame of ``frames`` into sequence folder ``folder`` (creating its sub-folders)."""
    for kind in (*IMAGES, *ARRAYS):
        (folder / kind).mkdir(parents=True, exist_ok=True)
    for i, t in enumerate(frames.frame_ids):
        name = frame_name(int(t))
        images = {"rgb": frames.rgb[i][..., ::-1], "semantic": frames.semantic[i], "instance": frames.instance[i],
                  "moving": frames.moving[i].astype(np.uint8) * 255}
        for kind, image in images.items():
            path = folder / kind / f"{name}.png"
            if not cv2.imwrite(str(path), np.ascontiguousarray(image)):
                raise DataError(f"{path}: could not write the image")
        for kind in ARRAYS:
            np.save(folder / kind / f"{name}.npy", getattr(frames, kind)[i].astype(np.float32))


def write_camera(folder: Path, K: np.ndarray, poses: np.ndarray) -> None:
    """Writes ``camera.json`` of a sequence: ``K`` ``(3, 3)`` and ``poses`` ``(T, 4, 4)`` camera-to-world."""
    folder.mkdir(parents=True, exist_ok=True)
    text = json.dumps({"K": np.asarray(K, float).tolist(), "poses": np.asarray(poses, float).tolist()})
    (folder / "camera.json").write_text(text)


def read_camera(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """``K`` ``(3, 3)`` and ``poses`` ``(T, 4, 4)`` of a sequence folder.

    Raises:
        DataError: when ``camera.json`` is missing, unreadable or malformed.
    """
    path = folder / "camera.json"
    data = read_json(path, "camera file")
    try:
        K, poses = np.asarray(data["K"], np.float64), np.asarray(data["poses"], np.float64)
    except (ValueError, KeyError, TypeError) as error:
        raise DataError(f"{path}: cannot read the camera ({error}); expected {{\"K\": 3x3, \"poses\": [4x4, ...]}}")
    if K.shape != (3, 3) or poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise DataError(f"{path}: expected \"K\" of shape (3, 3) and \"poses\" of shape (T, 4, 4), got "
                        f"{K.shape} and {poses.shape}")
    check_intrinsics(torch.from_numpy(K), path)
    return K, poses


def read_frames(folder: Path, ids: Sequence[int], poses: np.ndarray, size: tuple[int, int]) -> Frames:
    """Reads frames ``ids`` of sequence folder ``folder``.

    Args:
        folder: the sequence folder.
        ids: frame indices.
        poses: ``(T, 4, 4)`` the sequence's camera-to-world poses (from :func:`read_camera`).
        size: ``(H, W)`` every map must have.

    Raises:
        DataError: naming the file, when a file is missing, unreadable or of the wrong shape.
    """
    stacks: dict[str, list[np.ndarray]] = {kind: [] for kind in (*IMAGES, *ARRAYS)}
    H, W = size
    shapes = {"rgb": (H, W, 3), "flow": (H, W, 2), "residual_flow": (H, W, 2)}
    for t in ids:
        name = frame_name(int(t))
        for kind, dtype in IMAGES.items():
            path = folder / kind / f"{name}.png"
            image = decode_image(path, f"{kind} image", cv2.IMREAD_UNCHANGED)
            check(path, image, shapes.get(kind, (H, W)), dtype)
            stacks[kind].append(image[..., ::-1] if kind == "rgb" else image)
        for kind in ARRAYS:
            path = folder / kind / f"{name}.npy"
            try:
                array = np.load(path)
            except (OSError, ValueError, EOFError) as error:  # EOFError: an empty file
                raise DataError(f"{path}: missing or not a readable .npy file ({error})")
            check(path, array, shapes.get(kind, (H, W)), np.float32)
            stacks[kind].append(array)
    arrays = {kind: np.stack(values) for kind, values in stacks.items()}
    arrays["moving"] = arrays["moving"] > 127
    ids = np.asarray(ids, dtype=np.int64)
    return Frames(frame_ids=ids, poses=poses[ids].astype(np.float32), **arrays)


def check(path: Path, array: np.ndarray, shape: tuple[int, ...], dtype: type) -> None:
    """Raises :class:`DataError` naming ``path`` unless ``array`` has ``shape`` and ``dtype``."""
    if array.shape != shape or array.dtype != dtype:
        raise DataError(f"{path}: expected {np.dtype(dtype).name} of shape {shape}, got {array.dtype} {array.shape}")
