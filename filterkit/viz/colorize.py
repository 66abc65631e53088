"""Pictures of what a filter computes: segmentation overlays, depth, optical flow and the update gate.

Every function takes tensors (one frame, no batch dimension) and returns an ``(H, W, 3)`` uint8 RGB array ready to
be written as PNG or a video frame.
"""

from __future__ import annotations

import numpy as np
import torch
from matplotlib import colormaps
from torch import Tensor

from filterkit.data.labels import PALETTE
from filterkit.viz.palette import palette_lut

_LUT = palette_lut()


def to_uint8_image(image: Tensor) -> np.ndarray:
    """An RGB image ``(3, H, W)`` in ``[0, 1]`` as ``(H, W, 3)`` uint8."""
    if image.dim() != 3 or image.shape[0] != 3:
        raise ValueError(f"image: expected shape (3, H, W), got {tuple(image.shape)}")
    return (image.detach().float().clamp(0, 1) * 255).round().byte().permute(1, 2, 0).cpu().numpy()


#: Colour of the pixels whose depth or flow is not a finite number.
INVALID_COLOR = (0, 0, 0)


def _classes(labels: Tensor) -> np.ndarray:
    """Train ids as a numpy array, with every id outside ``[0, 255]`` made the ignore id 255."""
    if labels.dim() != 2:
        raise ValueError(f"labels: expected shape (H, W), got {tuple(labels.shape)}")
    ids = labels.detach().long().cpu().numpy()
    return np.where((ids >= 0) & (ids <= 255), ids, 255)


def colorize_labels(labels: Tensor) -> np.ndarray:
    """Train ids ``(H, W)`` in the Cityscapes colours (ignored pixels and ids of no class black), ``(H, W, 3)``
    uint8."""
    return _LUT[_classes(labels)]


def overlay_labels(image: Tensor, labels: Tensor, alpha: float = 0.5) -> np.ndarray:
    """The segmentation blended over the image: ``alpha * colour + (1 - alpha) * image``; ignored pixels show the image.

    Args:
        image: ``(3, H, W)`` RGB in ``[0, 1]``.
        labels: ``(H, W)`` train ids; ``255`` and every id of no class are not coloured.
        alpha: opacity of the colours, in ``[0, 1]``.

    Returns:
        ``(H, W, 3)`` uint8.
    """
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha: expected an opacity in [0, 1], got {alpha}")
    rgb, colours = to_uint8_image(image).astype(np.float32), colorize_labels(labels).astype(np.float32)
    if rgb.shape != colours.shape:
        raise ValueError(f"image {tuple(image.shape)} and labels {tuple(labels.shape)} must share H and W")
    labelled = (_classes(labels) < len(PALETTE))[..., None]
    blended = np.where(labelled, alpha * colours + (1 - alpha) * rgb, rgb)
    return blended.round().astype(np.uint8)


def apply_colormap(values: np.ndarray, cmap: str, vmin: float, vmax: float) -> np.ndarray:
    """Values ``(H, W)`` through a matplotlib colour map over ``[vmin, vmax]``, ``(H, W, 3)`` uint8."""
    normalised = np.clip((values - vmin) / max(vmax - vmin, 1e-12), 0.0, 1.0)
    return (colormaps[cmap](normalised)[..., :3] * 255).round().astype(np.uint8)


def colorize_depth(depth: Tensor, cmap: str = "magma") -> np.ndarray:
    """Depth as monodepth2 shows it: the disparity ``1 / depth`` over ``[min, 95th percentile]``, near is bright; the
    range is taken over the finite values, and a pixel whose depth is not finite (NaN) is :data:`INVALID_COLOR`.

    Args:
        depth: ``(1, H, W)`` or ``(H, W)`` depth, metres, positive.
        cmap: matplotlib colour map name.

    Returns:
        ``(H, W, 3)`` uint8.
    """
    depth = depth.detach().float().cpu()
    if depth.dim() == 3 and depth.shape[0] == 1:
        depth = depth[0]
    if depth.dim() != 2:
        raise ValueError(f"depth: expected shape (1, H, W) or (H, W), got {tuple(depth.shape)}")
    disp = (1.0 / depth.clamp(min=1e-6)).numpy()
    valid = np.isfinite(disp)
    if not valid.any():
        return np.broadcast_to(np.asarray(INVALID_COLOR, np.uint8), (*disp.shape, 3)).copy()
    rgb = apply_colormap(np.where(valid, disp, 0.0), cmap, float(disp[valid].min()),
                         float(np.percentile(disp[valid], 95)))
    rgb[~valid] = INVALID_COLOR
    return rgb


def _color_wheel() -> np.ndarray:
    """The 55 hues of the Middlebury flow colour wheel (Baker et al., "A Database and Evaluation Methodology for
    Optical Flow", IJCV 2011): red-yellow 15, yellow-green 6, green-cyan 4, cyan-blue 11, blue-magenta 13,
    magenta-red 6 steps. Returns ``(55, 3)`` float in ``[0, 1]``."""
    segments = ((15, (1, 0, 0), (1, 1, 0)), (6, (1, 1, 0), (0, 1, 0)), (4, (0, 1, 0), (0, 1, 1)),
                (11, (0, 1, 1), (0, 0, 1)), (13, (0, 0, 1), (1, 0, 1)), (6, (1, 0, 1), (1, 0, 0)))
    rows = [np.outer(1 - np.arange(n) / n, start) + np.outer(np.arange(n) / n, end) for n, start, end in segments]
    return np.concatenate(rows)


_WHEEL = _color_wheel()


def colorize_flow(flow: Tensor, max_magnitude: float | None = None) -> np.ndarray:
    """Optical flow in the Middlebury colour coding: hue is the direction, saturation the magnitude.

    Args:
        flow: ``(2, H, W)`` flow ``(dx, dy)``, pixels.
        max_magnitude: magnitude shown fully saturated; by default the largest in ``flow``. Larger ones are darkened.

    Returns:
        ``(H, W, 3)`` uint8; zero flow is white, a pixel whose flow is not finite :data:`INVALID_COLOR`.
    """
    if flow.dim() != 3 or flow.shape[0] != 2:
        raise ValueError(f"flow: expected shape (2, H, W), got {tuple(flow.shape)}")
    u, v = flow.detach().double().cpu().numpy()
    valid = np.isfinite(u) & np.isfinite(v)
    u, v = np.where(valid, u, 0.0), np.where(valid, v, 0.0)
    radius = np.hypot(u, v)
    scale = max_magnitude if max_magnitude is not None else float(radius.max())
    radius = radius / max(scale, 1e-12)
    position = (np.arctan2(-v, -u) / np.pi + 1) / 2 * (len(_WHEEL) - 1)  # in [0, 54]
    k0 = np.floor(position).astype(int)
    k1 = (k0 + 1) % len(_WHEEL)
    f = (position - k0)[..., None]
    hue = (1 - f) * _WHEEL[k0] + f * _WHEEL[k1]
    r = radius[..., None]
    colour = np.where(r <= 1, 1 - r * (1 - hue), 0.75 * hue)
    rgb = (colour * 255).round().astype(np.uint8)
    rgb[~valid] = INVALID_COLOR
    return rgb


def colorize_gate(update_gate: Tensor) -> np.ndarray:
    """The update gate ``u`` of the fusion averaged over channels, as in the paper's "effect of each stage" figure:
    light where the filter keeps its propagated state (``u`` near 1), dark where it takes the observation.

    Args:
        update_gate: ``(C, H, W)`` gate in ``[0, 1]``.

    Returns:
        ``(H, W, 3)`` uint8 grey levels ``255 * mean_c u``.
    """
    if update_gate.dim() != 3:
        raise ValueError(f"update_gate: expected shape (C, H, W), got {tuple(update_gate.shape)}")
    mean = update_gate.detach().float().mean(0).clamp(0, 1).cpu()
    grey = (mean * 255).round().to(torch.uint8).numpy()
    return np.repeat(grey[..., None], 3, axis=2)
