"""Clip augmentation that keeps the geometry right.

Every spatial operation transforms all frames of a :class:`~filterkit.data.sample.Clip` and everything that lives in
their pixel grid together: the intrinsics ``K`` (``crop_intrinsics``, ``scale_intrinsics``, ``flip_intrinsics`` of
:mod:`filterkit.geometry`), labels, depth, masks, optical flow (whose ``dx, dy`` are rescaled with the image and whose
``dx`` changes sign under a horizontal flip) and camera poses (mirrored with the image). Colour jitter changes the
images only, with one draw for the whole clip (photometric losses compare frames, so they must see the same
colours) or one per frame.

:func:`augment_clip` draws every random choice from a ``torch.Generator``: the same generator state gives the same
clip, whatever the DataLoader worker that runs it. The paper augments with "color jittering, mirroring and random
cropping" (MCDS-VSS, "Experiment Setup").
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import Field, model_validator
from torch import Tensor
from torchvision.transforms.v2 import functional as TF

from filterkit.data.sample import Clip
from filterkit.errors import DataError
from filterkit.geometry import crop_intrinsics, flip_intrinsics, scale_intrinsics
from filterkit.registry import PluginArgs


class ColorJitterArgs(PluginArgs):
    """Colour jitter ranges; each factor is drawn uniformly and applied in this order.

    Attributes:
        brightness: brightness factor in ``[1 - brightness, 1 + brightness]``.
        contrast: contrast factor in ``[1 - contrast, 1 + contrast]``.
        saturation: saturation factor in ``[1 - saturation, 1 + saturation]``.
        hue: hue shift in ``[-hue, hue]`` (fraction of the colour circle, at most 0.5).
        per_clip: one draw for the whole clip (True) or one per frame (False).
    """

    brightness: float = Field(0.2, ge=0.0, le=1.0)
    contrast: float = Field(0.2, ge=0.0, le=1.0)
    saturation: float = Field(0.2, ge=0.0, le=1.0)
    hue: float = Field(0.05, ge=0.0, le=0.5)
    per_clip: bool = True


class AugmentArgs(PluginArgs):
    """What :func:`augment_clip` does to a training clip.

    Attributes:
        crop_scale: range of the random crop's side, as a fraction of the image side (height and width alike);
            ``(1, 1)`` disables cropping. The crop is resized back to the output size.
        hflip: mirror the clip with probability 1/2.
        color_jitter: colour jitter ranges, or None for none.
    """

    crop_scale: tuple[float, float] = (1.0, 1.0)
    hflip: bool = True
    color_jitter: ColorJitterArgs | None = ColorJitterArgs()

    @model_validator(mode="after")
    def _check_crop_scale(self) -> AugmentArgs:
        low, high = self.crop_scale
        if not 0.0 < low <= high <= 1.0:
            raise ValueError(f"crop_scale must satisfy 0 < low <= high <= 1, got {self.crop_scale}")
        return self


def _spatial(clip: Clip, op, *, flow_scale: tuple[float, float] = (1.0, 1.0)) -> dict:
    """Applies ``op(tensor, mode)`` to every pixel-grid field; flow is also multiplied by ``(sx, sy)``."""
    out = {"images": op(clip.images, "bilinear"), "labels": op(clip.labels[:, None].float(), "nearest")[:, 0].long()}
    if clip.depth is not None:
        out["depth"] = op(clip.depth, "nearest")
    if clip.moving is not None:
        out["moving"] = op(clip.moving.float(), "nearest") > 0.5
    scale = clip.images.new_tensor(flow_scale).view(1, 2, 1, 1)
    for name in ("flow", "residual_flow"):
        if getattr(clip, name) is not None:
            out[name] = op(getattr(clip, name), "bilinear") * scale
    return out


def crop_clip(clip: Clip, top: int, left: int, height: int, width: int) -> Clip:
    """Crops every frame to rows ``top:top+height`` and columns ``left:left+width``; shifts ``K`` by the corner.

    Args:
        clip: clip with images ``(T, 3, H, W)``.
        top, left: corner of the window in pixels.
        height, width: window size in pixels; the window must lie inside the image.

    Returns:
        The cropped clip, images ``(T, 3, height, width)``, ``K`` from ``crop_intrinsics(K, left, top)``.
    """
    H, W = clip.images.shape[-2:]
    if not (0 <= top and 0 <= left and 0 < height and 0 < width and top + height <= H and left + width <= W):
        raise ValueError(f"crop window (top={top}, left={left}, height={height}, width={width}) "
                         f"is not inside the {H}x{W} image")
    fields = _spatial(clip, lambda x, mode: x[..., top:top + height, left:left + width])
    return replace(clip, **fields, K=crop_intrinsics(clip.K[None], left, top)[0])


def resize_clip(clip: Clip, size: tuple[int, int]) -> Clip:
    """Resizes every frame to ``size = (H', W')`` and scales ``K`` with it.

    Images and flow are resampled bilinearly (antialiased when shrinking), labels, depth and masks by nearest
    neighbour; flow vectors are multiplied by ``(W'/W, H'/H)``.

    Returns:
        The resized clip (the clip itself when it already has that size).
    """
    H, W = clip.images.shape[-2:]
    if (H, W) == tuple(size):
        return clip

    def resample(x: Tensor, mode: str) -> Tensor:
        if mode == "nearest":
            return F.interpolate(x, size=size, mode="nearest-exact")
        return F.interpolate(x, size=size, mode="bilinear", align_corners=False, antialias=True)

    sx, sy = size[1] / W, size[0] / H
    fields = _spatial(clip, resample, flow_scale=(sx, sy))
    return replace(clip, **fields, K=scale_intrinsics(clip.K[None], sx, sy)[0])


_MIRROR = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0]))


def hflip_clip(clip: Clip) -> Clip:
    """Mirrors every frame left-right.

    ``K`` becomes ``flip_intrinsics(K, W)``, flow ``(dx, dy)`` becomes ``(-dx, dy)`` at the mirrored pixel, and
    camera-to-world poses ``T`` become ``S T S`` with ``S = diag(-1, 1, 1, 1)`` (the mirrored camera moving through
    the mirrored world).
    """
    W = clip.images.shape[-1]
    fields = _spatial(clip, lambda x, mode: x.flip(-1), flow_scale=(-1.0, 1.0))
    if clip.poses is not None:
        mirror = _MIRROR.to(clip.poses)
        fields["poses"] = mirror @ clip.poses @ mirror
    return replace(clip, **fields, K=flip_intrinsics(clip.K[None], W)[0])


def _uniform(generator: torch.Generator, low: float, high: float, n: int) -> Tensor:
    return low + (high - low) * torch.rand(n, generator=generator, dtype=torch.float64)


def color_jitter_clip(clip: Clip, args: ColorJitterArgs, generator: torch.Generator) -> Clip:
    """Jitters brightness, contrast, saturation and hue (in that order), per clip or per frame.

    Args:
        clip: clip with images ``(T, 3, H, W)`` in ``[0, 1]``.
        args: the ranges and ``per_clip``.
        generator: source of the random factors.

    Returns:
        The clip with jittered images (clamped to ``[0, 1]``); nothing else changes.
    """
    n = 1 if args.per_clip else clip.num_frames
    brightness = _uniform(generator, 1 - args.brightness, 1 + args.brightness, n)
    contrast = _uniform(generator, 1 - args.contrast, 1 + args.contrast, n)
    saturation = _uniform(generator, 1 - args.saturation, 1 + args.saturation, n)
    hue = _uniform(generator, -args.hue, args.hue, n)
    groups = [clip.images] if args.per_clip else list(clip.images.split(1))
    jittered = []
    for i, frames in enumerate(groups):
        frames = TF.adjust_brightness(frames, brightness[i].item())
        frames = TF.adjust_contrast(frames, contrast[i].item())
        frames = TF.adjust_saturation(frames, saturation[i].item())
        jittered.append(TF.adjust_hue(frames, hue[i].item()))
    return replace(clip, images=torch.cat(jittered))


def augment_clip(clip: Clip, args: AugmentArgs, size: tuple[int, int] | None, generator: torch.Generator) -> Clip:
    """Random crop and resize, horizontal flip and colour jitter of a whole clip.

    The crop side fraction ``s`` is drawn from ``args.crop_scale``, the ``(round(s H), round(s W))`` window is
    placed uniformly in the image and resized to ``size`` (or back to ``(H, W)`` when ``size`` is None, so that
    every clip of a batch has one size); then the clip is mirrored with probability 1/2 and colour-jittered.

    Args:
        clip: clip with images ``(T, 3, H, W)``.
        args: what to do.
        size: output ``(H', W')``, or None for the input size.
        generator: source of every random choice (deterministic for a given state).

    Returns:
        The augmented clip with images ``(T, 3, H', W')`` and ``K`` for them.
    """
    H, W = clip.images.shape[-2:]
    scale = _uniform(generator, *args.crop_scale, 1).item()
    height, width = max(1, round(scale * H)), max(1, round(scale * W))
    top = int(torch.randint(H - height + 1, (1,), generator=generator))
    left = int(torch.randint(W - width + 1, (1,), generator=generator))
    clip = resize_clip(crop_clip(clip, top, left, height, width), size or (H, W))
    if args.hflip and torch.rand(1, generator=generator).item() < 0.5:
        clip = hflip_clip(clip)
    if args.color_jitter is not None:
        clip = color_jitter_clip(clip, args.color_jitter, generator)
    return clip


def item_generator(seed: int, epoch: int, index: int) -> torch.Generator:
    """The generator that augments item ``index`` in ``epoch``: a function of the three numbers only.

    Seeding per item (rather than per worker) makes a batch independent of the number of DataLoader workers and of
    the order in which they run.
    """
    state = np.random.SeedSequence([seed, epoch, index]).generate_state(1)[0]
    return torch.Generator().manual_seed(int(state))


def prepare_clip(clip: Clip, *, hood_crop: int, size: tuple[int, int] | None, augmentation: AugmentArgs | None,
                 generator: torch.Generator) -> Clip:
    """What every dataset does to a clip as read: drop the hood, then augment (training) or only resize.

    Args:
        clip: clip at the resolution of the files.
        hood_crop: number of bottom rows (the ego-vehicle's hood) to drop; ``K`` is unchanged by it.
        size: output ``(H', W')``, or None to keep the size after the hood crop.
        augmentation: what :func:`augment_clip` does, or None for no augmentation.
        generator: source of the augmentation's random choices (see :func:`item_generator`).

    Raises:
        DataError: ``hood_crop`` drops more than half the rows of the clip's frames (a hood is a strip at the
            bottom of the frame, not most of it).
    """
    H, W = clip.images.shape[-2:]
    if 2 * hood_crop > H:
        raise DataError(f"hood_crop={hood_crop} drops more than half the rows of the {H}x{W} frames of sequence "
                        f"{clip.sequence!r}: it counts the bottom rows of the files as stored that the ego-vehicle's "
                        f"hood covers, at most {H // 2} here")
    if hood_crop:
        clip = crop_clip(clip, 0, 0, H - hood_crop, W)
    if augmentation is not None:
        return augment_clip(clip, augmentation, size, generator)
    return resize_clip(clip, size) if size else clip
