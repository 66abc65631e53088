"""What the filter checks of its parts' outputs, so that a plugin that breaks its interface is an error that names it,
the tensor and what its interface promises, not a failure further on in another module.

Shapes are compared exactly; a dtype must be the input's, float32, or autocast's where it is on.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from filterkit.errors import FilterkitError
from filterkit.filter.interfaces import FeatureInfo
from filterkit.filter.state import INTERMEDIATES, Features


class PluginOutputError(FilterkitError, ValueError):
    """A filter part returned something its interface does not allow."""


def _name(part: nn.Module, role: str) -> str:
    return f"{role} {type(part).__name__}"


def _check_tensor(part: str, name: str, value: object, shape: tuple[int, ...], like: Tensor) -> None:
    if not isinstance(value, Tensor):
        raise PluginOutputError(f"{part} returned {name} as a {type(value).__name__}, expected a tensor of shape "
                                f"{shape}")
    if tuple(value.shape) != shape:
        raise PluginOutputError(f"{part} returned {name} of shape {tuple(value.shape)}, expected {shape}")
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
    if len(features.skips) != len(info.skip_channels):
        raise PluginOutputError(f"{part} returned {len(features.skips)} skip(s), its feature_info declares "
                                f"{len(info.skip_channels)}")
    for i, (skip, channels, stride) in enumerate(zip(features.skips, info.skip_channels, info.skip_strides)):
        _check_tensor(part, f"skips[{i}]", skip, (B, channels, H // stride, W // stride), images)
    return features


def check_pose(head: nn.Module, outputs: object, like: Tensor) -> tuple[Tensor, Tensor]:
    """``(vec, camera)`` of a pose head if ``vec`` is ``(B, 6)`` and the camera state a tensor of batch ``B``."""
    part = _name(head, "pose_head")
    if not (isinstance(outputs, tuple) and len(outputs) == 2):
        raise PluginOutputError(f"{part} returned a {type(outputs).__name__}, expected (pose vector, camera state)")
    vec, camera = outputs
    _check_tensor(part, "the pose vector", vec, (like.shape[0], 6), like)
    if not isinstance(camera, Tensor) or camera.shape[0] != like.shape[0]:
        raise PluginOutputError(f"{part} returned a camera state of {getattr(camera, 'shape', type(camera).__name__)}"
                                f", expected a tensor of batch {like.shape[0]}")
    return vec, camera


def check_flow(head: nn.Module, flow: object, source: Tensor) -> Tensor:
    """``flow`` if it is ``(B, 2, h, w)`` in the source's dtype (any grid: a head that reads pixels has its own)."""
    part = _name(head, "flow_head")
    shape = tuple(flow.shape[-2:]) if isinstance(flow, Tensor) and flow.dim() == 4 else (1, 1)
    _check_tensor(part, "the flow", flow, (source.shape[0], 2, *shape), source)
    return flow


def check_state(part: nn.Module, role: str, state: object, given: Tensor) -> Tensor:
    """``state`` if it has the shape (and a dtype) of the state ``given`` to the part (a predict step, a fusion)."""
    _check_tensor(_name(part, role), "a scene state", state, tuple(given.shape), given)
    return state


def check_intermediates(part: nn.Module, role: str, intermediates: dict[str, Tensor]) -> None:
    """That a predict step or a fusion reports only ``StepOutputs`` fields (:data:`INTERMEDIATES`)."""
    unknown = set(intermediates) - INTERMEDIATES
    if unknown:
        raise PluginOutputError(f"{_name(part, role)} reported unknown intermediates {sorted(unknown)}; known: "
                                f"{sorted(INTERMEDIATES)}")


def check_feature_info(encoder: nn.Module) -> FeatureInfo:
    """``encoder.feature_info`` if it is a :class:`FeatureInfo` with one stride per skip."""
    info = getattr(encoder, "feature_info", None)
    if not isinstance(info, FeatureInfo) or len(info.skip_channels) != len(info.skip_strides):
        raise PluginOutputError(f"{_name(encoder, 'backbone')} declares feature_info {info!r}, expected a "
                                "filterkit.filter.FeatureInfo with one stride per skip channel count")
    return info
