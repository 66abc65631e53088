"""Reading images, label maps, intrinsics and video frames, with errors that name the file.

Every reader raises :class:`filterkit.errors.DataError` naming the path when a file is missing, cannot be decoded or
does not hold what it should, so that a broken download fails with the file to look at, not with a shape error deep
in a training step.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import Tensor

from filterkit.data.labels import IGNORE_INDEX, NUM_CLASSES, label_ids_to_train_ids
from filterkit.errors import DataError, VideoEnded


def path_text(path: Path) -> str:
    """``path`` as a message about a missing file gives it: a relative path with the working directory it is read
    from (a recipe's paths are)."""
    return str(path) if path.is_absolute() else f"{path} (relative to the working directory {Path.cwd()})"


def _read_bytes(path: Path, what: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise DataError(f"missing {what}: {path}") from None
    except OSError as exc:
        raise DataError(f"cannot read {what} {path}: {exc}") from None


def decode_image(path: Path, what: str, flags: int) -> np.ndarray:
    """The image file ``path`` decoded by OpenCV with ``flags``; a :class:`DataError` naming ``what`` and ``path``
    when it is missing, unreadable or not an image."""
    data = np.frombuffer(_read_bytes(path, what), dtype=np.uint8)
    array = cv2.imdecode(data, flags) if data.size else None
    if array is None:
        raise DataError(f"cannot decode {what} (corrupt or not an image): {path}")
    return array


def read_image(path: Path) -> Tensor:
    """Reads an 8-bit image file (PNG, JPEG, ...) as RGB.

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


def check_intrinsics(K: Tensor, source: object) -> Tensor:
    """``K`` if it is a pinhole camera matrix: finite, ``fx, fy > 0``, last row ``[0, 0, 1]``.

    Raises:
        DataError: it is not (the message names ``source``, the file or field it came from).
    """
    finite = bool(torch.isfinite(K).all())
    if not finite or K[0, 0] <= 0 or K[1, 1] <= 0 or K[2].tolist() != [0.0, 0.0, 1.0]:
        raise DataError(f"intrinsics must be finite with fx, fy > 0 and a last row [0, 0, 1], got {K.tolist()}: "
                        f"{source}")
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


def read_json(path: Path, what: str) -> object:
    """The JSON document in ``path``; a :class:`DataError` naming ``what`` and ``path`` when it is missing,
    unreadable or not JSON."""
    try:
        return json.loads(_read_bytes(path, what))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{what} is not valid JSON ({exc}): {path}") from None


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
    text = _read_bytes(calib_path, "KITTI calibration file").decode("utf-8", errors="replace")
    match = re.search(rf"^{key}:(.*)$", text, flags=re.MULTILINE)
    try:
        P = np.array(match.group(1).split(), dtype=np.float64).reshape(3, 4) if match else None
    except ValueError:
        P = None
    if P is None:
        raise DataError(f"KITTI calibration file has no line '{key}: <12 numbers>': {calib_path}")
    return check_intrinsics(intrinsics_matrix(P[0, 0], P[1, 1], P[0, 2], P[1, 2]), calib_path)


#: Captures a forked process inherited, kept referenced for its lifetime so that no destructor releases them.
_INHERITED_CAPTURES: list[cv2.VideoCapture] = []


class VideoFile:
    """Access to the frames of a video file through OpenCV (FFmpeg backend), fastest in order.

    The capture stays open between reads: a read that starts at the frame after the last one read decodes on without
    seeking (online inference reads every frame once, in order, and gets each exactly), any other start opens the
    file again and seeks. A copy in another process (a DataLoader worker, forked or spawned) opens its own capture:
    one inherited through a fork is set aside unreleased, as releasing the parent's FFmpeg state in the child hangs.

    Args:
        path: the video file (any container/codec OpenCV's FFmpeg backend decodes: mp4, avi, mkv, mov...).

    Raises:
        DataError: the file is missing or OpenCV cannot open it or report its frame count.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise DataError(f"missing video file: {self.path}")
        capture = self._open()
        self.num_frames = self.reported_frames = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        self.size = (int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)), int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)))
        capture.release()
        if self.num_frames <= 0:
            raise DataError(f"cannot tell the number of frames of video file (unsupported container?): {self.path}")
        self._capture: cv2.VideoCapture | None = None
        self._owner = os.getpid()  # the process that opened the capture
        self._next = 0  # the frame the open capture decodes next

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_capture": None}  # a capture cannot be pickled; each process opens its own

    def _forget_inherited(self) -> None:
        """Sets aside a capture this process inherited through a fork, without releasing it: its destructor would
        release the parent's FFmpeg state in the child, which can hang."""
        if self._owner != os.getpid():
            if self._capture is not None:
                _INHERITED_CAPTURES.append(self._capture)
            self._capture, self._owner = None, os.getpid()

    def _open(self) -> cv2.VideoCapture:
        capture = cv2.VideoCapture(str(self.path))
        if not capture.isOpened():
            raise DataError(f"cannot open video file (corrupt or unsupported codec): {self.path}")
        return capture

    def close(self) -> None:
        """Releases the open capture, if any (the next read opens it again)."""
        self._forget_inherited()
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def __len__(self) -> int:
        return self.num_frames

    def count_decodable(self) -> int:
        """The frames the stream holds, which may be fewer than the container reports (:attr:`reported_frames`; a
        truncated file, a variable frame rate): checks the last one and, if it does not decode, counts them by
        decoding all; :attr:`num_frames` becomes that count.

        Raises:
            DataError: not even the first frame decodes.
        """
        try:
            self.read([self.num_frames - 1])
            return self.num_frames
        except DataError:  # the stream ends before it (VideoEnded), or a seek there fails
            pass
        finally:
            self.close()  # no capture left open in the process that builds the dataset
        capture, count = self._open(), 0
        while capture.grab():
            count += 1
        capture.release()
        if not count:
            raise DataError(f"cannot decode frame 0 of video file: {self.path}")
        self.num_frames = count
        return count

    def read(self, indices: list[int]) -> Tensor:
        """Decodes frames ``indices`` (sorted or not), reading forward from the first.

        Returns:
            ``(len(indices), 3, H, W)`` float32 RGB in ``[0, 1]``.

        Raises:
            VideoEnded: a frame after the first read cannot be decoded: the stream ends before the count its
                container reports (or is corrupt there; OpenCV does not tell the two apart).
            DataError: the first frame read cannot be decoded (the message names the file and the frame index).
        """
        first, last = min(indices), max(indices)
        self._forget_inherited()
        if self._capture is None or self._next != first:
            self.close()
            self._capture = self._open()
            if first and not self._capture.set(cv2.CAP_PROP_POS_FRAMES, first):
                self.close()
                raise DataError(f"cannot seek to frame {first} of video file: {self.path}")
        decoded = {}
        for index in range(first, last + 1):
            ok, bgr = self._capture.read()
            if not ok:
                self.close()
                error = VideoEnded if index > 0 else DataError
                raise error(f"cannot decode frame {index} of video file, whose container reports {self.num_frames} "
                            f"frames: {self.path}")
            decoded[index] = bgr
        self._next = last + 1
        frames = np.stack([decoded[i][..., ::-1] for i in indices])
        return torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float().div_(255.0)
