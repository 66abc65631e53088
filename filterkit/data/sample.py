"""Typed samples that every dataset returns and every training stage consumes.

A dataset yields one :class:`Clip` per item: the frames a stage samples around an anchor frame
(a triplet ``(t - tau, t, t + tau)`` for stage 1, a pair for stage 2, a clip of ``T`` frames for
stages 3 and 4), with the intrinsics of the tensors as they are after augmentation and whatever
ground truth the dataset has. :func:`collate_clips` stacks clips into a batch with a leading
``B`` dimension; optional ground truth is kept only when every clip of the batch has it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields, replace

import torch
from torch import Tensor

from filterkit.errors import DataError


@dataclass
class Clip:
    """Frames of one video with their intrinsics, labels and optional ground truth.

    Shapes are given for one clip; after :func:`collate_clips` every tensor gains a leading
    batch dimension ``B``.

    Attributes:
        images: ``(T, 3, H, W)`` float32 RGB in ``[0, 1]``.
        K: ``(3, 3)`` float32 intrinsics in pixels of ``images``.
        labels: ``(T, H, W)`` int64 Cityscapes train ids, ``255`` ignored (all 255 where unlabelled).
        label_mask: ``(T,)`` bool, True for frames whose labels are annotations.
        frame_ids: ``(T,)`` int64 index of each frame in its sequence.
        depth: ``(T, 1, H, W)`` float32 metres, or None.
        poses: ``(T, 4, 4)`` float32 camera-to-world (OpenCV axes), or None.
        flow: ``(T, 2, H, W)`` float32 forward optical flow from frame t to frame t+1 of the
            *sequence* (pixels, ``(dx, dy)``), or None.
        residual_flow: ``(T, 2, H, W)`` float32 part of ``flow`` due to object motion alone, or None.
        moving: ``(T, 1, H, W)`` bool mask of independently moving pixels, or None.
        sequence: name of the sequence the frames come from.
    """

    images: Tensor
    K: Tensor
    labels: Tensor
    label_mask: Tensor
    frame_ids: Tensor
    depth: Tensor | None = None
    poses: Tensor | None = None
    flow: Tensor | None = None
    residual_flow: Tensor | None = None
    moving: Tensor | None = None
    sequence: str | list[str] = ""

    @property
    def num_frames(self) -> int:
        """Number of frames ``T`` (the second dimension once batched)."""
        return self.images.shape[-4]

    def map_tensors(self, fn: Callable[[Tensor], Tensor]) -> "Clip":
        """Returns a copy with ``fn`` applied to every tensor (optional fields that are None stay None)."""
        return replace(self, **{f.name: fn(getattr(self, f.name)) for f in fields(self)
                                if isinstance(getattr(self, f.name), Tensor)})

    def to(self, device: torch.device | str, non_blocking: bool = False) -> "Clip":
        """Returns a copy with every tensor moved to ``device``."""
        return self.map_tensors(lambda t: t.to(device, non_blocking=non_blocking))

    def pin_memory(self) -> "Clip":
        """Returns a copy in page-locked host memory (what a ``DataLoader`` with ``pin_memory`` calls), so that
        ``to(cuda, non_blocking=True)`` copies asynchronously."""
        return self.map_tensors(Tensor.pin_memory)


OPTIONAL_FIELDS = ("depth", "poses", "flow", "residual_flow", "moving")


#: field -> (shape with ``T``, ``H``, ``W`` for the clip's sizes, the dtypes allowed) of what :class:`Clip` documents
CLIP_FIELDS = {
    "images": (("T", 3, "H", "W"), (torch.float32,)),
    "K": ((3, 3), (torch.float32,)),
    "labels": (("T", "H", "W"), (torch.int64,)),
    "label_mask": (("T",), (torch.bool,)),
    "frame_ids": (("T",), (torch.int64,)),
    "depth": (("T", 1, "H", "W"), (torch.float32,)),
    "poses": (("T", 4, 4), (torch.float32,)),
    "flow": (("T", 2, "H", "W"), (torch.float32,)),
    "residual_flow": (("T", 2, "H", "W"), (torch.float32,)),
    "moving": (("T", 1, "H", "W"), (torch.bool,)),
}


#: how far outside [0, 1] an image's values may lie (an antialiased resize overshoots by a few float32 steps)
IMAGE_RANGE_TOLERANCE = 1e-3


def check_clip(clip: object) -> Clip:
    """``clip`` if it is a :class:`Clip` whose tensors have the shapes and dtypes its docstring gives, for its
    ``T`` frames of ``H x W``, and whose images lie in ``[0, 1]`` (within :data:`IMAGE_RANGE_TOLERANCE`): what a
    dataset plugin returns, checked before it is batched.

    Raises:
        DataError: the item is no ``Clip``, or a field is not what :class:`Clip` documents (the message names it).
    """
    if not isinstance(clip, Clip):
        raise DataError(f"a dataset item is a {type(clip).__name__}, expected a filterkit.data.sample.Clip")
    T, _, H, W = clip.images.shape if isinstance(clip.images, Tensor) and clip.images.dim() == 4 else (0, 0, 0, 0)
    sizes = {"T": T, "H": H, "W": W}
    for name, (pattern, dtypes) in CLIP_FIELDS.items():
        value = getattr(clip, name)
        if value is None and name in OPTIONAL_FIELDS:
            continue
        shape = tuple(sizes.get(n, n) for n in pattern)
        expected = f"a {' or '.join(map(str, dtypes))} tensor of shape ({', '.join(map(str, pattern))}) = {shape}"
        if not isinstance(value, Tensor):
            raise DataError(f"Clip.{name} of sequence {clip.sequence!r} is a {type(value).__name__}, expected "
                            f"{expected}")
        if tuple(value.shape) != shape or value.dtype not in dtypes:
            raise DataError(f"Clip.{name} of sequence {clip.sequence!r} is a {value.dtype} tensor of shape "
                            f"{tuple(value.shape)}, expected {expected}")
    low, high = (float(v) for v in clip.images.aminmax()) if clip.images.numel() else (0.0, 0.0)
    if not (-IMAGE_RANGE_TOLERANCE <= low and high <= 1 + IMAGE_RANGE_TOLERANCE):  # NaN fails too
        raise DataError(f"Clip.images of sequence {clip.sequence!r} hold values in [{low:.7g}, {high:.7g}], expected "
                        "finite values in [0, 1] (images in [0, 255] are divided by 255)")
    return clip


def collate_clips(clips: list[Clip]) -> Clip:
    """Stacks clips into a batch (``torch.utils.data.DataLoader``'s ``collate_fn``), each first checked
    (:func:`check_clip`).

    Required tensors are stacked along a new first dimension. An optional ground-truth field is
    stacked when every clip has it and dropped (None) otherwise.

    Raises:
        DataError: a clip is not what :class:`Clip` documents.
        ValueError: when clips disagree on the number of frames or the image size.
    """
    for clip in clips:
        check_clip(clip)
    shapes = {tuple(c.images.shape) for c in clips}
    if len(shapes) != 1:
        raise ValueError(f"collate_clips: clips of one batch must share (T, 3, H, W); got {sorted(shapes)}")
    batch = {
        name: torch.stack([getattr(c, name) for c in clips])
        for name in ("images", "K", "labels", "label_mask", "frame_ids")
    }
    for name in OPTIONAL_FIELDS:
        values = [getattr(c, name) for c in clips]
        batch[name] = torch.stack(values) if all(v is not None for v in values) else None
    return Clip(**batch, sequence=[c.sequence for c in clips])
