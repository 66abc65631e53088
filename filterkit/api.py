"""The Python API of a trained filter: ``filterkit.load(checkpoint)`` returns a filter run online with ``step(frame)``.

Example::

    import filterkit
    f = filterkit.load("runs/synthetic/mcds_vss/temporal/final.pt", intrinsics=(fx, fy, cx, cy))
    for frame in frames:                      # (3, H, W) float in [0, 1], or (H, W, 3) uint8 RGB
        out = f.step(frame)                   # filterkit.filter.state.StepOutputs
        labels = out.logits.argmax(1)         # (1, H, W) train ids
        depth = out.depth                     # (1, 1, h, w) metres at the state stride (None at the first frame)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from pydantic import BaseModel, ValidationError
from torch import Tensor, nn

from filterkit.data.io import intrinsics_matrix
from filterkit.errors import CheckpointError
from filterkit.filter.build import build_filter
from filterkit.filter.state import FilterState, StepOutputs
from filterkit.recipe.load import named_components
from filterkit.recipe.schema import recipe_model
from filterkit.train.checkpoint import check_compatible, load_trained_modules, read_checkpoint
from filterkit.train.distributed import pick_device


def checkpoint_recipe(checkpoint: dict[str, Any]) -> BaseModel:
    """The resolved recipe a checkpoint was trained with, validated against the plugins installed now.

    Raises:
        CheckpointError: the checkpoint holds no recipe, or it no longer validates (a plugin was removed).
    """
    text = checkpoint.get("recipe")
    where = checkpoint.get("path", "checkpoint")
    if not isinstance(text, str):
        raise CheckpointError(f"{where}: holds no recipe, so its model cannot be rebuilt")
    try:
        data = yaml.safe_load(text)
        return recipe_model(named=named_components(data)).model_validate(data)
    except (ValidationError, yaml.YAMLError) as exc:
        raise CheckpointError(f"{where}: its recipe does not validate with the installed plugins:\n{exc}") from None


def load_model(checkpoint: str | Path, device: str | torch.device = "auto", recipe: BaseModel | None = None
               ) -> tuple[nn.Module, BaseModel, dict]:
    """Rebuilds the filter of a checkpoint from its stored recipe and loads its weights, in eval mode.

    Args:
        checkpoint: a checkpoint written by ``filterkit train``.
        device: ``auto`` | ``cpu`` | ``cuda`` or a torch device.
        recipe: build this recipe's filter instead and load the modules the checkpoint has trained into it
            (the per-frame model from the full model's stage-1 checkpoint).

    Returns:
        ``(model, recipe, checkpoint)``: the filter on ``device``, its recipe, the checkpoint's metadata.

    Raises:
        CheckpointError: the file is not a loadable filterkit checkpoint.
    """
    payload = read_checkpoint(Path(checkpoint))
    payload["path"] = str(checkpoint)
    if recipe is None:
        recipe = checkpoint_recipe(payload)
        model = build_filter(recipe.model)
        check_compatible(model, payload)
        model.load_state_dict(payload["model"])
    else:
        model = build_filter(recipe.model)
        load_trained_modules(model, checkpoint)
    device = pick_device(device) if isinstance(device, str) else device
    return model.to(device).eval(), recipe, payload


def needs_intrinsics(model: nn.Module) -> bool:
    """Whether a filter's predict steps use the camera intrinsics (those that warp with depth and ego-motion)."""
    return any("depth_decoder" in step.requires or "pose_head" in step.requires for step in model.predict_steps)


def as_frame(frame: Tensor | np.ndarray) -> Tensor:
    """A frame as a ``(1, 3, H, W)`` float tensor in ``[0, 1]``.

    Args:
        frame: ``(3, H, W)`` or ``(1, 3, H, W)`` float tensor in ``[0, 1]``, or an ``(H, W, 3)`` uint8 RGB array.
    """
    if isinstance(frame, np.ndarray):
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"frame: expected an (H, W, 3) uint8 RGB array, got {frame.shape} {frame.dtype}")
        return torch.from_numpy(np.ascontiguousarray(frame)).permute(2, 0, 1)[None].float() / 255.0
    if frame.dim() == 3:
        frame = frame[None]
    if frame.dim() != 4 or frame.shape[:2] != (1, 3) or not frame.is_floating_point():
        raise ValueError(f"frame: expected a float (3, H, W) or (1, 3, H, W) tensor, got {tuple(frame.shape)} "
                         f"{frame.dtype}")
    return frame


def _camera_matrix(K: Tensor) -> Tensor:
    """``(1, 3, 3)`` float intrinsics from a ``(3, 3)`` (or ``(1, 3, 3)``) matrix."""
    if K.numel() != 9:
        raise ValueError(f"K: expected (3, 3) intrinsics in pixels, got shape {tuple(K.shape)}")
    return K.reshape(1, 3, 3).float()


class OnlineFilter:
    """A trained filter run online on one video, one frame per :meth:`step`.

    Args:
        model: the filter (``filterkit.filter.StructuredFilter``), in eval mode.
        recipe: its recipe.
        K: ``(3, 3)`` intrinsics of the frames in pixels, or None (then every frame must be given one, or the
            filter must not need them).
        decode_stages: also decode the segmentation after each predict step (``logits_ego``,
            ``logits_propagated``) for the "effect of each stage" panel; costs one decoder pass per stage.
    """

    def __init__(self, model: nn.Module, recipe: BaseModel, K: Tensor | None = None, *, decode_stages: bool = False):
        self.model, self.recipe, self.decode_stages = model, recipe, decode_stages
        self.device = next(model.parameters()).device
        self.K = None if K is None else _camera_matrix(K)
        self.state: FilterState | None = None
        self.size: tuple[int, int] | None = None  # of the video's frames, set by its first

    def reset(self) -> None:
        """Forgets the state: the next frame starts a new video."""
        self.state, self.size = None, None

    def _intrinsics(self, K: Tensor | None, size: tuple[int, int]) -> Tensor:
        K = self.K if K is None else _camera_matrix(K)
        if K is None:
            if needs_intrinsics(self.model):
                raise ValueError("this filter warps with depth and ego-motion and needs the camera intrinsics: "
                                 "give filterkit.load(..., intrinsics=(fx, fy, cx, cy)) or step(frame, K=...)")
            H, W = size  # unused by the filter's steps; any pinhole will do
            K = intrinsics_matrix(W, W, (W - 1) / 2, (H - 1) / 2)[None]
        return K.to(self.device)

    @torch.no_grad()
    def step(self, frame: Tensor | np.ndarray, K: Tensor | None = None) -> StepOutputs:
        """Filters the next frame.

        Args:
            frame: ``(3, H, W)`` float in ``[0, 1]`` or ``(H, W, 3)`` uint8 RGB; ``H`` and ``W`` divisible by the
                filter's stride, and the size of the video's first frame.
            K: ``(3, 3)`` intrinsics of this frame, overriding those given at load time.

        Returns:
            The step's outputs with a batch dimension of 1 (``logits`` ``(1, K, H, W)``; ``depth``,
            ``residual_flow``, ``update_gate`` at the state stride, None on the first frame).
        """
        x = as_frame(frame).to(self.device)
        size = tuple(x.shape[-2:])
        if self.state is not None and size != self.size:
            raise ValueError(f"frame: {size[0]}x{size[1]}, but this video's frames are {self.size[0]}x{self.size[1]}; "
                             "call reset() before the frames of another video")
        K = self._intrinsics(K, size)
        if self.state is None:
            out, self.state = self.model.init(x, K)
            self.size = size
        else:
            out, self.state = self.model.step(x, K, self.state, decode_propagated=self.decode_stages,
                                              decode_ego=self.decode_stages)
        return out


def load(checkpoint: str | Path, *, intrinsics: tuple[float, float, float, float] | Tensor | None = None,
         device: str = "auto", decode_stages: bool = False) -> OnlineFilter:
    """Loads a trained filter for online use.

    Args:
        checkpoint: a checkpoint written by ``filterkit train`` (its recipe is stored in it).
        intrinsics: ``(fx, fy, cx, cy)`` or a ``(3, 3)`` matrix in pixels of the frames to come; needed by
            filters that warp with depth and ego-motion unless each :meth:`OnlineFilter.step` gets ``K``.
        device: ``auto`` | ``cpu`` | ``cuda``.
        decode_stages: decode each predict step's state too (see :class:`OnlineFilter`).

    Returns:
        An :class:`OnlineFilter`; call ``step(frame)`` per frame.

    Raises:
        CheckpointError: the checkpoint cannot be loaded.
        ValueError: ``intrinsics`` are neither four numbers nor a ``(3, 3)`` matrix.
    """
    if not (intrinsics is None or isinstance(intrinsics, Tensor) or len(intrinsics) == 4):
        raise ValueError(f"intrinsics: expected (fx, fy, cx, cy) or a (3, 3) matrix, got {intrinsics!r}")
    model, recipe, _ = load_model(checkpoint, device)
    K = intrinsics if intrinsics is None or isinstance(intrinsics, Tensor) else intrinsics_matrix(*intrinsics)
    return OnlineFilter(model, recipe, K, decode_stages=decode_stages)
