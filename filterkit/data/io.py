"""Reading images, label maps and JSON files, with errors that name the file.

Every reader raises :class:`filterkit.errors.DataError` naming the path when a file is missing, cannot be decoded or
does not hold what it should, so that a broken download fails with the file to look at, not with a shape error deep
in a training step.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import Tensor

from filterkit.data.labels import IGNORE_INDEX, NUM_CLASSES, label_ids_to_train_ids
from filterkit.errors import DataError


def path_text(path: Path) -> str:
    """``path`` as a message about a missing file gives it: a relative path with the working directory it is read
    from (a recipe's paths are)."""
    return str(path) if path.is_absolute() else f"{path} (relative to the working directory {Path.cwd()})"


def read_bytes(path: Path, what: str) -> bytes:
    """The bytes of ``path``; a :class:`DataError` naming ``what`` and ``path`` when it is missing or unreadable."""
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise DataError(f"missing {what}: {path}") from None
    except OSError as exc:
        raise DataError(f"cannot read {what} {path}: {exc}") from None


def decode_image(path: Path, what: str, flags: int) -> np.ndarray:
    """The image file ``path`` decoded by OpenCV with ``flags``; a :class:`DataError` naming ``what`` and ``path``
    when it is missing, unreadable or not an image."""
    data = np.frombuffer(read_bytes(path, what), dtype=np.uint8)
    array = cv2.imdecode(data, flags) if data.size else None
    if array is None:
        raise DataError(f"cannot decode {what} (corrupt or not an image): {path}")
    return array


def read_image(path: Path) -> Tensor:
    """Reads an image file (PNG, JPEG, ...) as 8-bit RGB, as ``cv2.IMREAD_COLOR`` does: a grey image in all three
    channels, an alpha channel dropped, 16 bits scaled to 8.

    Args:
        path: image file.

    Returns:
        ``(3, H, W)`` float32 RGB in ``[0, 1]``.

    Raises:
        DataError: the file is missing or cannot be decoded (message names ``path``).
    """
    # the pixels as stored: a JPEG's EXIF orientation would turn the frame against its labels and intrinsics
    bgr = decode_image(path, "image", cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    return torch.from_numpy(np.ascontiguousarray(bgr[..., ::-1])).permute(2, 0, 1).float().div_(255.0)


def read_images(paths: list[Path]) -> Tensor:
    """Reads the frames of a clip, which must all have one size.

    Returns:
        ``(T, 3, H, W)`` float32 RGB in ``[0, 1]``.

    Raises:
        DataError: a file is missing, cannot be decoded, or differs in size from the first frame (names the file).
    """
    images = [read_image(paths[0])]
    for path in paths[1:]:
        images.append(read_image(path))
        if images[-1].shape != images[0].shape:
            raise DataError(f"frame of size {tuple(images[-1].shape[1:])} in a clip of {tuple(images[0].shape[1:])} "
                            f"frames (first {paths[0]}): {path}")
    return torch.stack(images)


def read_label(path: Path, size: tuple[int, int] | None = None) -> Tensor:
    """Reads a single-channel 8-bit label image (train ids or label ids) without conversion.

    Args:
        path: PNG holding one id per pixel.
        size: the ``(H, W)`` the label image must have (that of its frame), or None.

    Returns:
        ``(H, W)`` int64 ids as stored.

    Raises:
        DataError: the file is missing, cannot be decoded, is not a single-channel 8-bit image or is not ``size``.
    """
    array = decode_image(path, "label image", cv2.IMREAD_UNCHANGED)
    if array.ndim != 2 or array.dtype != np.uint8:
        raise DataError(
            f"expected a single-channel 8-bit label image (one id per pixel), got shape {array.shape} "
            f"{array.dtype}: {path}"
        )
    if size is not None and array.shape != tuple(size):
        raise DataError(f"label image of size {array.shape} for a frame of size {tuple(size)}: {path}")
    return torch.from_numpy(array).long()


def read_train_ids(path: Path, size: tuple[int, int] | None, label_format: str) -> Tensor:
    """Reads a label image as train ids: ``labelIds`` converted (:func:`~filterkit.data.labels.label_ids_to_train_ids`),
    ``trainIds`` checked to hold train ids only.

    Returns:
        ``(H, W)`` int64 train ids ``0..18``, :data:`~filterkit.data.labels.IGNORE_INDEX` elsewhere.

    Raises:
        DataError: what :func:`read_label` raises; a ``trainIds`` image with other ids (label ids, most likely).
    """
    ids = read_label(path, size)
    if label_format == "labelIds":
        return label_ids_to_train_ids(ids)
    bad = ids[(ids >= NUM_CLASSES) & (ids != IGNORE_INDEX)].unique()
    if bad.numel():
        raise DataError(f"label image holds ids {bad[:6].tolist()}, which are no train ids (0-{NUM_CLASSES - 1}, "
                        f"{IGNORE_INDEX} ignored); if it holds Cityscapes label ids, read it as labelIds: {path}")
    return ids


def read_json(path: Path, what: str) -> object:
    """The JSON document in ``path``; a :class:`DataError` naming ``what`` and ``path`` when it is missing,
    unreadable or not JSON."""
    try:
        return json.loads(read_bytes(path, what))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{what} is not valid JSON ({exc}): {path}") from None
