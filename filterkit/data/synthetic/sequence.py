"""Frames of one synthetic sequence with all their ground truth, rendered on demand from the sequence's seed."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
import torch

from filterkit.data.cityscapes import CAMERA_SIZE
from filterkit.data.synthetic.nuisance import Nuisance, apply_nuisance
from filterkit.data.synthetic.render import Renderer
from filterkit.data.synthetic.scene import Scene, make_scene
from filterkit.geometry import scale_intrinsics

CITYSCAPES_K = np.array([[2262.52, 0.0, 1096.98], [0.0, 2265.30, 513.137], [0.0, 0.0, 1.0]])  # of CAMERA_SIZE images


def cityscapes_intrinsics(size: tuple[int, int]) -> np.ndarray:
    """``(3, 3)`` intrinsics of the Cityscapes camera (``fx = 2262.52``, ``fy = 2265.30``, ``cx = 1096.98``,
    ``cy = 513.137`` at 2048 x 1024) resized to ``size`` ``(H, W)`` by ``filterkit.geometry.scale_intrinsics``."""
    sy, sx = size[0] / CAMERA_SIZE[0], size[1] / CAMERA_SIZE[1]
    return scale_intrinsics(torch.from_numpy(CITYSCAPES_K)[None], sx, sy)[0].numpy()


@dataclass
class Frames:
    """Some frames of one sequence, stacked along the first axis (``n`` frames of ``H x W``).

    Attributes:
        frame_ids: ``(n,)`` int64 indices in the sequence.
        rgb: ``(n, H, W, 3)`` uint8 camera images (with nuisance).
        semantic: ``(n, H, W)`` uint8 Cityscapes train ids.
        instance: ``(n, H, W)`` uint16 instance ids.
        moving: ``(n, H, W)`` bool mask of independently moving pixels.
        depth: ``(n, H, W)`` float32 z-depth (metres).
        flow: ``(n, H, W, 2)`` float32 forward flow to the next frame (pixels, ``(dx, dy)``).
        residual_flow: ``(n, H, W, 2)`` float32 part of ``flow`` due to object motion.
        poses: ``(n, 4, 4)`` float32 camera-to-world, OpenCV camera axes.
    """

    frame_ids: np.ndarray
    rgb: np.ndarray
    semantic: np.ndarray
    instance: np.ndarray
    moving: np.ndarray
    depth: np.ndarray
    flow: np.ndarray
    residual_flow: np.ndarray
    poses: np.ndarray

    def take(self, rows: Sequence[int] | np.ndarray) -> Frames:
        """The frames at positions ``rows`` of this stack."""
        return Frames(**{f.name: getattr(self, f.name)[np.asarray(rows)] for f in fields(self)})


class RenderedSequence:
    """The synthetic sequence of one seed, rendered frame by frame as asked.

    Args:
        seed: the scene seed.
        frames: number of frames.
        size: ``(H, W)``.
        K: ``(3, 3)`` intrinsics of ``size`` images.
        nuisance: camera nuisance applied to the images.
        frame_rate: frames per second.
    """

    def __init__(self, seed: int, frames: int, size: tuple[int, int], K: np.ndarray, nuisance: Nuisance,
                 frame_rate: float):
        self.seed, self.length, self.size, self.K, self.nuisance = seed, frames, size, K, nuisance
        self.frame_rate = frame_rate
        self._renderer: Renderer | None = None

    @property
    def name(self) -> str:
        """The sequence's folder name: its seed, seven digits."""
        return f"{self.seed:07d}"

    @property
    def key(self) -> tuple:
        """What identifies the sequence's frames (for caches)."""
        return "rendered", self.seed, self.length, tuple(self.size), self.K.tobytes(), self.nuisance, self.frame_rate

    @property
    def scene(self) -> Scene:
        """The scene (made on first use)."""
        return self.renderer.scene

    @property
    def renderer(self) -> Renderer:
        """The renderer of the scene (made on first use)."""
        if self._renderer is None:
            self._renderer = Renderer(make_scene(self.seed, self.length, self.frame_rate), self.K, self.size)
        return self._renderer

    def frames(self, ids: Sequence[int]) -> Frames:
        """Renders frames ``ids`` with all their ground truth."""
        rendered = [self.renderer.frame(int(t)) for t in ids]
        rgb = [apply_nuisance(f.rgb, f.flow, self.nuisance, self.seed, int(t)) for f, t in zip(rendered, ids)]
        stack = {name: np.stack([getattr(f, name) for f in rendered])
                 for name in ("semantic", "instance", "moving", "depth", "flow", "residual_flow")}
        poses = self.scene.camera[np.asarray(ids, dtype=np.int64)].astype(np.float32)
        return Frames(frame_ids=np.asarray(ids, dtype=np.int64), rgb=np.stack(rgb), poses=poses, **stack)
