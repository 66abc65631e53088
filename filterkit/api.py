"""The Python API of a trained filter: ``filterkit.load(checkpoint)`` returns a filter run online with ``step(frame)``.

Example::

    import filterkit
    f = filterkit.load("runs/synthetic/mcds_vss/temporal/final.pt", intrinsics=(fx, fy, cx, cy))
    for frame in frames:                      # torch (3, H, W) float in [0, 1], or numpy (H, W, 3) uint8 RGB
        out = f.step(frame)                   # filterkit.filter.state.StepOutputs
        labels = out.logits.argmax(1)         # (1, H, W) train ids
        depth = out.depth                     # (1, 1, h, w) D_{t-1}, the depth the step warped with, at the state
                                              # stride, in the model's unit (docs/online.md, "Scale"); None at first
"""

from __future__ import annotations

import numbers
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from pydantic import BaseModel
from torch import Tensor, nn

from filterkit.data.calibration import check_intrinsics, check_principal_point, intrinsics_matrix
from filterkit.data.sample import IMAGE_RANGE_TOLERANCE
from filterkit.errors import CheckpointError, DataError, FilterkitError, RecipeError
from filterkit.filter.build import build_filter
from filterkit.filter.frame_size import frame_size_problem
from filterkit.filter.state import FilterState, StepOutputs
from filterkit.recipe.load import load_recipe, validate_recipe
from filterkit.train.checkpoint import check_compatible, load_trained_modules, read_checkpoint, trained_modules
from filterkit.train.distributed import pick_device


class OnlineInputError(FilterkitError, ValueError):
    """A frame, intrinsics or frame size the online filter cannot filter (a ``ValueError`` too, as it was)."""


#: a camera's intrinsics in pixels: ``(fx, fy, cx, cy)`` or a ``(3, 3)`` matrix
Intrinsics = tuple[float, float, float, float] | Tensor | np.ndarray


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
        return validate_recipe(yaml.safe_load(text), Path(where))
    except (RecipeError, yaml.YAMLError) as exc:
        raise CheckpointError(f"{where}: its recipe does not validate with the plugins installed now (is a plugin "
                              f"package it was trained with missing?):\n{exc}") from None


def load_model(checkpoint: str | Path, device: str | torch.device = "auto", recipe: BaseModel | None = None
               ) -> tuple[nn.Module, BaseModel, dict]:
    """Rebuilds the filter of a checkpoint from its stored recipe and loads its weights, in eval mode.

    Args:
        checkpoint: a checkpoint written by ``filterkit train``.
        device: ``auto`` or a torch device (:func:`online_device`).
        recipe: build this recipe's filter instead and load the modules the checkpoint has trained into it
            (the per-frame model from the full model's stage-1 checkpoint).

    Returns:
        ``(model, recipe, checkpoint)``: the filter on ``device``, in eval mode and with no parameter requiring a
        gradient, its recipe, the checkpoint's metadata.

    Raises:
        CheckpointError: the file is not a loadable filterkit checkpoint.
        FilterkitError: ``device`` is not one (:func:`online_device`).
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
    return model.to(online_device(device)).eval().requires_grad_(False), recipe, payload


def online_device(device: str | torch.device) -> torch.device:
    """The device of a loaded filter: ``auto`` (a GPU where there is one), or a CPU or CUDA torch device (``cpu``,
    ``cuda``, ``cuda:1``).

    Raises:
        FilterkitError: not a CPU or CUDA device, or a GPU this machine does not have.
    """
    if device == "auto":
        return pick_device("auto")
    given = device
    try:
        device = torch.device(device)
    except (RuntimeError, TypeError):
        device = None
    if device is None or device.type not in ("cpu", "cuda"):  # the filter's geometry and teachers: CPU or CUDA
        raise FilterkitError(f"device: expected auto, cpu, cuda or a CUDA device such as 'cuda:1', got {given!r}")
    if device.type == "cuda" and (device.index or 0) >= torch.cuda.device_count():
        raise FilterkitError(f"device: {str(device)!r}, but this machine shows {torch.cuda.device_count()} CUDA "
                             "device(s)")
    return device


def untrained_modules(model: nn.Module, checkpoint: dict) -> list[str]:
    """The paper modules with parameters that no stage up to ``checkpoint``'s trained (a stage-1 checkpoint's
    update gate and residual flow decoder, as initialised), sorted."""
    learnable = {name for name, module in model.paper_modules().items() if any(True for _ in module.parameters())}
    return sorted(learnable - set(trained_modules(checkpoint)))


def needs_intrinsics(model: nn.Module) -> bool:
    """Whether a filter's predict steps use the camera intrinsics (those that warp with depth and ego-motion)."""
    return any("depth_decoder" in step.requires or "pose_head" in step.requires for step in model.predict_steps)


def as_frame(frame: Tensor | np.ndarray) -> Tensor:
    """A frame as a ``(1, 3, H, W)`` float32 tensor in ``[0, 1]``.

    Args:
        frame: ``(3, H, W)`` or ``(1, 3, H, W)`` torch float tensor in ``[0, 1]`` (any float dtype), or an
            ``(H, W, 3)`` numpy uint8 RGB array (any strides).

    Raises:
        OnlineInputError: anything else, a value outside ``[0, 1]`` (a frame in ``[0, 255]``; by more than
            :data:`~filterkit.data.sample.IMAGE_RANGE_TOLERANCE`, the overshoot of an antialiased resize, which is
            clamped) or not finite.
    """
    if isinstance(frame, np.ndarray):
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8 or 0 in frame.shape:
            raise OnlineInputError(f"frame: expected an (H, W, 3) uint8 RGB array, got {frame.shape} {frame.dtype}")
        # a copy: the array may be read-only (np.asarray of a PIL image), or a view with negative strides
        # (frame[..., ::-1], BGR to RGB)
        return torch.from_numpy(np.array(frame, order="C")).permute(2, 0, 1)[None].float() / 255.0
    if not isinstance(frame, Tensor):
        raise OnlineInputError(f"frame: expected a torch tensor or a numpy array, got {type(frame).__name__}")
    if frame.shape[-3:-2] != (3,) or frame.dim() not in (3, 4) or frame.shape[:-3] not in ((), (1,)) \
            or not frame.is_floating_point() or frame.numel() == 0:
        raise OnlineInputError(f"frame: expected a float (3, H, W) or (1, 3, H, W) tensor, got {tuple(frame.shape)} "
                               f"{frame.dtype}")
    frame = frame.reshape(1, *frame.shape[-3:]).float()
    low, high = frame.aminmax()  # NaN where a value is NaN
    # one read of the device per frame
    if not bool((low >= -IMAGE_RANGE_TOLERANCE) & (high <= 1 + IMAGE_RANGE_TOLERANCE)):
        if not (low.isfinite() and high.isfinite()):
            raise OnlineInputError("frame: holds values that are not finite (NaN or infinite)")
        raise OnlineInputError(f"frame: expected values in [0, 1], got [{low.item():.7g}, {high.item():.7g}] (a frame "
                               "in [0, 255] is divided by 255 first)")
    return frame.clamp(0.0, 1.0)


def camera_matrix(K: Intrinsics) -> Tensor:
    """``(1, 3, 3)`` float32 intrinsics from ``(fx, fy, cx, cy)`` or a ``(3, 3)`` (or ``(1, 3, 3)``) matrix.

    Raises:
        OnlineInputError: neither (four numbers may be a sequence, an array or a tensor), or not a pinhole camera
            (:func:`~filterkit.data.calibration.check_intrinsics`).
    """
    values = torch.as_tensor(K, dtype=torch.float32).cpu() if isinstance(K, np.ndarray | Tensor) else None
    if values is not None and values.numel() == 9:
        matrix = values.reshape(3, 3)
    elif values is not None and values.shape == (4,):
        matrix = intrinsics_matrix(*values.tolist())
    elif isinstance(K, tuple | list) and len(K) == 4 and all(isinstance(v, numbers.Real) and not isinstance(v, bool)
                                                              for v in K):
        matrix = intrinsics_matrix(*map(float, K))
    else:
        got = f"shape {tuple(values.shape)}" if values is not None else repr(K)
        raise OnlineInputError(f"intrinsics: expected (fx, fy, cx, cy) or a (3, 3) matrix in pixels, got {got}")
    try:
        return check_intrinsics(matrix, "intrinsics")[None]
    except DataError as exc:
        raise OnlineInputError(str(exc)) from None


class OnlineFilter:
    """A trained filter run online on one video, one frame per :meth:`step`.

    Args:
        model: the filter (``filterkit.filter.StructuredFilter``), in eval mode.
        recipe: its recipe.
        K: intrinsics of the frames in pixels (``(fx, fy, cx, cy)`` or ``(3, 3)``), or None (then every frame must
            be given them, or the filter must not need them).
        decode_stages: also decode the segmentation after each predict step (``logits_ego``,
            ``logits_propagated``) for the "effect of each stage" panel; costs one decoder pass per stage.
    """

    def __init__(self, model: nn.Module, recipe: BaseModel, K: Intrinsics | None = None, *,
                 decode_stages: bool = False):
        self.model, self.recipe, self.decode_stages = model, recipe, decode_stages
        self.device = next(model.parameters()).device
        self.K = None if K is None else camera_matrix(K)
        self.state: FilterState | None = None

    def reset(self) -> None:
        """Forgets the state: the next frame starts a new video."""
        self.state = None

    def _intrinsics(self, K: Intrinsics | None, size: tuple[int, int]) -> Tensor:
        K = self.K if K is None else camera_matrix(K)
        if K is None:
            if needs_intrinsics(self.model):
                raise OnlineInputError("this filter warps with depth and ego-motion and needs the camera intrinsics: "
                                       "give filterkit.load(..., intrinsics=(fx, fy, cx, cy)) or step(frame, K=...)")
            H, W = size  # unused by the filter's steps; any pinhole will do
            K = intrinsics_matrix(W, W, (W - 1) / 2, (H - 1) / 2)[None]
        elif needs_intrinsics(self.model):
            try:
                check_principal_point(K[0], size, "intrinsics")
            except DataError as exc:
                raise OnlineInputError(str(exc)) from None
            (H, W), cx, cy = size, float(K[0, 0, 2]), float(K[0, 1, 2])
            if self.state is None and (abs(cx - (W - 1) / 2) > W / 5 or abs(cy - (H - 1) / 2) > H / 5):
                warnings.warn(f"intrinsics: the principal point ({cx:g}, {cy:g}) lies more than a fifth of the "
                              f"{H}x{W} frame from its centre: are they those of another frame size? (in pixels of "
                              "the frames given, scaled with them)", stacklevel=4)  # the caller of step()
        return K.to(self.device)

    @torch.no_grad()
    def step(self, frame: Tensor | np.ndarray, K: Intrinsics | None = None) -> StepOutputs:
        """Filters the next frame.

        The first frame of a video is also run through one filter step on itself (its outputs dropped), so that a
        frame size the filter cannot run on fails there, not at the second frame.

        Args:
            frame: torch ``(3, H, W)`` float in ``[0, 1]`` or numpy ``(H, W, 3)`` uint8 RGB; ``H`` and ``W``
                divisible by the filter's stride, and the size of the video's first frame.
            K: intrinsics of this frame (``(fx, fy, cx, cy)`` or ``(3, 3)``), overriding those given at load time.

        Returns:
            The step's outputs with a batch dimension of 1 (``logits`` ``(1, K, H, W)``; ``depth`` ``D_{t-1}`` and
            ``update_gate`` at the state stride, ``residual_flow`` on its decoder's grid, each None on the first
            frame; :class:`~filterkit.filter.state.StepOutputs`).

        Raises:
            OnlineInputError: a frame or intrinsics of another form (:func:`as_frame`, :func:`camera_matrix`),
                intrinsics whose principal point lies a frame away (another frame size's) for a filter that warps
                with them, a frame of
                another size than the video's first, or a first frame the filter cannot run on; an
                ``online.state`` set to something else than a :class:`FilterState`.
        """
        x = as_frame(frame).to(self.device)
        size = tuple(x.shape[-2:])
        if self.state is not None:
            self._check_state(size)
        K = self._intrinsics(K, size)
        if self.state is None:
            out, self.state = self._first(x, K)
        else:
            out, self.state = self.model.step(x, K, self.state, decode_propagated=self.decode_stages,
                                              decode_ego=self.decode_stages)
        return out

    def _check_state(self, size: tuple[int, int]) -> None:
        """That ``self.state`` (possibly set from another filter's) is a state of one frame of ``size``."""
        if not isinstance(self.state, FilterState):
            raise OnlineInputError(f"state: expected a filterkit.filter.FilterState or None, got "
                                   f"{type(self.state).__name__}")
        batch, video = self.state.scene.shape[0], tuple(self.state.features.image_size)
        if batch != 1:
            raise OnlineInputError(f"state: holds {batch} videos (a batch of {batch}); the online filter runs one")
        if size != video:
            raise OnlineInputError(f"frame: {size[0]}x{size[1]}, but this video's frames are {video[0]}x{video[1]}; "
                                   "call reset() before the frames of another video")

    def _first(self, x: Tensor, K: Tensor) -> tuple[StepOutputs, FilterState]:
        """``init`` on the video's first frame, and one step on it that checks the filter runs on its size."""
        problem = frame_size_problem(tuple(x.shape[-2:]), self.model.stride)
        if problem:
            raise OnlineInputError(f"frame of {problem}")
        try:
            out, state = self.model.init(x, K)
            self.model.step(x, K, state, decode_propagated=False)
        except FilterkitError:
            raise
        except Exception as error:  # a plugin's own limit: a padding wider than the grid, an empty level...
            (H, W), stride = x.shape[-2:], self.model.stride
            raise OnlineInputError(f"frame: the filter does not run on frames of {H}x{W} (a state grid of "
                                   f"{H // stride}x{W // stride}): {type(error).__name__}: {error}") from error
        return out, state


def load(checkpoint: str | Path, *, intrinsics: Intrinsics | None = None, device: str = "auto",
         decode_stages: bool = False, recipe: str | Path | BaseModel | None = None) -> OnlineFilter:
    """Loads a trained filter for online use.

    Args:
        checkpoint: a checkpoint written by ``filterkit train`` (its recipe is stored in it).
        intrinsics: ``(fx, fy, cx, cy)`` or a ``(3, 3)`` matrix in pixels of the frames to come; needed by
            filters that warp with depth and ego-motion unless each :meth:`OnlineFilter.step` gets ``K``.
        device: ``auto`` (a GPU where there is one) or a torch device: ``cpu``, ``cuda``, ``cuda:1``.
        decode_stages: decode each predict step's state too (see :class:`OnlineFilter`).
        recipe: build this recipe's filter (a path or a loaded recipe) and give it the modules the checkpoint has
            trained, e.g. ``recipes/synthetic/per_frame.yaml`` for the per-frame model of a stage-1 checkpoint;
            None for the checkpoint's own recipe.

    Returns:
        An :class:`OnlineFilter`; call ``step(frame)`` per frame.

    Raises:
        CheckpointError: the checkpoint cannot be loaded.
        FilterkitError: ``intrinsics`` are not a pinhole camera's four numbers or ``(3, 3)`` matrix, or ``device``
            is not a device of this machine.

    Warns:
        UserWarning: the filter has modules that no stage up to the checkpoint's trained (a stage-1 checkpoint
        loaded with its own recipe: the update gate and the residual flow decoder are as initialised).
    """
    K = None if intrinsics is None else camera_matrix(intrinsics)
    recipe = load_recipe(recipe) if isinstance(recipe, str | Path) else recipe
    model, recipe, payload = load_model(checkpoint, device, recipe)
    untrained = untrained_modules(model, payload)
    if untrained:
        warnings.warn(f"{checkpoint}: no stage up to {payload['stage']!r} trained the filter's {', '.join(untrained)}; "
                      "give load(..., recipe=) the recipe of the model it is (e.g. the per-frame one)", stacklevel=2)
    return OnlineFilter(model, recipe, K, decode_stages=decode_stages)
