"""What the filter checks of its parts' outputs, so that a plugin that breaks its interface is an error that names it,
the tensor and what its interface promises, not a failure further on in another module.

Shapes are compared exactly (a letter in an expected shape, ``(B, 2, h, w)``, is any size); a tensor must be on its
input's device, and its dtype the input's, float32, or autocast's where it is on.
"""

from __future__ import annotations

import operator
from typing import Any

import torch
from torch import Tensor, nn

from filterkit.errors import FilterkitError
from filterkit.filter.interfaces import FeatureInfo
from filterkit.filter.state import INTERMEDIATE_SHAPES, INTERMEDIATES, Features


class PluginOutputError(FilterkitError, ValueError):
    """A filter part returned something its interface does not allow."""


#: the recipe field that names the plugin of each role (a flow teacher's is its stage's or the evaluation's, a
#: predict step's one of model.predict's)
FIELDS = {"backbone": "model.backbone", "seg_head": "model.seg_head", "depth_head": "model.depth_head",
          "pose_head": "model.pose_head", "flow_head": "model.flow_head", "fusion": "model.fusion"}


def _name(part: nn.Module, role: str) -> str:
    field = FIELDS.get(role)
    return f"{field + ': ' if field else ''}{role} {type(part).__name__}"


def _shape_text(shape: tuple[int | str, ...]) -> str:
    return f"({', '.join(map(str, shape))})"


def _check_tensor(part: str, name: str, value: object, shape: tuple[int | str, ...], like: Tensor) -> None:
    if not isinstance(value, Tensor):
        raise PluginOutputError(f"{part} returned {name} as a {type(value).__name__}, expected a tensor of shape "
                                f"{_shape_text(shape)}")
    if value.dim() != len(shape) or any(isinstance(n, int) and n != m for n, m in zip(shape, value.shape)):
        raise PluginOutputError(f"{part} returned {name} of shape {tuple(value.shape)}, expected "
                                f"{_shape_text(shape)}")
    if value.device != like.device:
        raise PluginOutputError(f"{part} returned {name} on {value.device}, expected its input's device, "
                                f"{like.device}")
    allowed = {like.dtype, torch.float32}
    if torch.is_autocast_enabled(like.device.type):
        allowed.add(torch.get_autocast_dtype(like.device.type))
    if value.dtype not in allowed:
        raise PluginOutputError(f"{part} returned {name} as {value.dtype}, expected "
                                f"{' or '.join(sorted(map(str, allowed)))} (its input's, float32 or autocast's)")


def check_features(encoder: nn.Module, features: object, images: Tensor) -> Features:
    """``features`` if they are what ``encoder.feature_info`` declares for ``images`` (``h`` and every skip)."""
    part, info = _name(encoder, "backbone"), encoder.feature_info
    if not isinstance(features, Features):
        raise PluginOutputError(f"{part} returned a {type(features).__name__}, expected filterkit.filter.Features")
    B, _, H, W = images.shape
    _check_tensor(part, "h", features.h, (B, info.channels, H // info.stride, W // info.stride), images)
    if not isinstance(features.skips, tuple | list):
        raise PluginOutputError(f"{part} returned skips as a {type(features.skips).__name__}, expected a tuple or "
                                "list of tensors (one per skip of its feature_info)")
    if len(features.skips) != len(info.skip_channels):
        raise PluginOutputError(f"{part} returned {len(features.skips)} skip(s), its feature_info declares "
                                f"{len(info.skip_channels)}")
    for i, (skip, channels, stride) in enumerate(zip(features.skips, info.skip_channels, info.skip_strides)):
        _check_tensor(part, f"skips[{i}]", skip, (B, channels, H // stride, W // stride), images)
    return features


def check_pose(head: nn.Module, outputs: object, like: Tensor) -> tuple[Tensor, Tensor]:
    """``(vec, camera)`` of a pose head if ``vec`` is ``(B, 6)`` and the camera state a tensor of batch ``B`` (any
    other dimensions), both on the device and of a dtype ``_check_tensor`` allows."""
    part = _name(head, "pose_head")
    if not (isinstance(outputs, tuple) and len(outputs) == 2):
        raise PluginOutputError(f"{part} returned a {type(outputs).__name__}, expected (pose vector, camera state)")
    vec, camera = outputs
    _check_tensor(part, "the pose vector", vec, (like.shape[0], 6), like)
    if not isinstance(camera, Tensor) or camera.dim() == 0 or camera.shape[0] != like.shape[0]:
        raise PluginOutputError(f"{part} returned a camera state of {getattr(camera, 'shape', type(camera).__name__)}"
                                f", expected a tensor of batch {like.shape[0]}")
    _check_tensor(part, "the camera state", camera, tuple(camera.shape), like)
    return vec, camera


def check_flow(head: nn.Module, flow: object, source: Tensor) -> Tensor:
    """``flow`` if it is ``(B, 2, h, w)`` on the source's grid, or any grid for a head that reads pixels
    (``FlowHead.reads_pixels``), which has its own."""
    grid = ("h", "w") if getattr(head, "reads_pixels", False) else tuple(source.shape[-2:])
    _check_tensor(_name(head, "flow_head"), "the flow", flow, (source.shape[0], 2, *grid), source)
    return flow


def check_logits(head: nn.Module, logits: object, scene: Tensor, num_classes: int) -> Tensor:
    """``logits`` if they are ``(B, K, h, w)`` for the filter's ``K`` classes (any grid: they are resized to the
    frame's)."""
    _check_tensor(_name(head, "seg_head"), "the logits", logits, (scene.shape[0], num_classes, "h", "w"), scene)
    return logits


def check_disparity(head: nn.Module, disp: object, strides: tuple[int, ...], scene: Tensor, image_size: tuple[int, int]
                    ) -> dict[int, Tensor]:
    """``disp`` if it maps each of ``strides`` to a ``(B, 1, H/stride, W/stride)`` disparity of the frame's size
    ``(H, W)``."""
    part = _name(head, "depth_head")
    if not isinstance(disp, dict):
        raise PluginOutputError(f"{part} returned a {type(disp).__name__}, expected a dict stride -> disparity")
    missing = [s for s in strides if s not in disp]
    if missing:
        raise PluginOutputError(f"{part} returned the disparity at strides {sorted(disp)}, not at the requested "
                                f"{missing} (its strides: {tuple(getattr(head, 'strides', ()))})")
    (H, W), B = image_size, scene.shape[0]
    for s in strides:
        _check_tensor(part, f"the disparity at stride {s}", disp[s], (B, 1, H // s, W // s), scene)
    return disp


def check_state(part: nn.Module, role: str, state: object, given: Tensor) -> Tensor:
    """``state`` if it has the shape (and a dtype) of the state ``given`` to the part (a predict step, a fusion)."""
    _check_tensor(_name(part, role), "a scene state", state, tuple(given.shape), given)
    return state


def check_returned(part: nn.Module, role: str, result: object, kind: type) -> None:
    """That a predict step or a fusion returned its result type (``PredictResult``, ``FusionResult``)."""
    if not isinstance(result, kind):
        raise PluginOutputError(f"{_name(part, role)} returned a {type(result).__name__}, expected a "
                                f"{kind.__module__}.{kind.__name__}")


def check_intermediates(part: nn.Module, role: str, intermediates: dict[str, Tensor], scene: Tensor,
                        image_size: tuple[int, int]) -> None:
    """That a predict step or a fusion reports only ``StepOutputs`` fields, each of the shape
    :data:`~filterkit.filter.state.INTERMEDIATE_SHAPES` gives for its ``scene`` state and frames of ``image_size``."""
    unknown = set(intermediates) - INTERMEDIATES
    if unknown:
        raise PluginOutputError(f"{_name(part, role)} reported unknown intermediates {sorted(unknown)}; known: "
                                f"{sorted(INTERMEDIATES)}")
    B, C, h, w = scene.shape
    sizes = {"B": B, "C": C, "h": h, "w": w, "H": image_size[0], "W": image_size[1]}
    for name, value in intermediates.items():
        shape = tuple(sizes.get(d, int(d) if d.isdigit() else d) for d in INTERMEDIATE_SHAPES[name].split())
        _check_tensor(_name(part, role), f"the intermediate {name}", value, shape, scene)


def _positive_whole(n: object) -> bool:
    """Whether ``n`` is a whole number above 0 (a Python, numpy or 0-d torch integer; not a bool or a float)."""
    try:
        return not isinstance(n, bool) and operator.index(n) > 0
    except TypeError:
        return False


def check_feature_info(encoder: nn.Module) -> FeatureInfo:
    """``encoder.feature_info`` if it is a :class:`FeatureInfo` of positive whole numbers with one stride per skip."""
    info = getattr(encoder, "feature_info", None)
    if not isinstance(info, FeatureInfo) or not isinstance(info.skip_channels, tuple | list) \
            or not isinstance(info.skip_strides, tuple | list) or len(info.skip_channels) != len(info.skip_strides):
        raise PluginOutputError(f"backbone {type(encoder).__name__} declares feature_info {info!r}, expected a "
                                "filterkit.filter.FeatureInfo with one stride per skip channel count")
    numbers = [info.channels, info.stride, *info.skip_channels, *info.skip_strides]
    if not all(_positive_whole(n) for n in numbers):
        raise PluginOutputError(f"backbone {type(encoder).__name__} declares feature_info {info!r}, expected "
                                "positive whole numbers of channels and strides")
    return info


@torch.no_grad()
def teacher_flow(teacher: nn.Module, source: Tensor, target: Tensor, clip: Any, pair: tuple[int, int],
                 source_warp: Tensor | None = None) -> Tensor:
    """A flow teacher's ``(B, 2, H, W)`` float32 flow from ``source`` to ``target``, frames ``pair`` of ``clip``
    (``source`` moved by the ego warp's displacement ``source_warp`` where not None), given the clip's ground truth
    where the teacher reads it (:attr:`~filterkit.filter.interfaces.FlowTeacher.needs_clip`).

    Raises:
        PluginOutputError: the teacher returned something else than a flow at the frames' pixels.
    """
    extra = {"clip": clip, "pair": pair, "source_warp": source_warp} if getattr(teacher, "needs_clip", False) else {}
    flow = teacher(source, target, **extra)
    B, _, H, W = source.shape
    _check_tensor(_name(teacher, "flow_teacher"), "the flow", flow, (B, 2, H, W), source)
    return flow.float()
