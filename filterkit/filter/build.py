"""Building a :class:`StructuredFilter` from a recipe's ``model`` section, with every part from the registry."""

from __future__ import annotations

from typing import Any

import torch
from pydantic import BaseModel
from torch import Tensor, nn

from filterkit.errors import FilterkitError, PluginLoadError, RecipeError, RecipeIssue
from filterkit.filter.contracts import PluginOutputError, check_feature_info
from filterkit.filter.fuse import Fusion
from filterkit.filter.interfaces import DepthHead, FlowHead, FlowTeacher, ImageEncoder, PoseHead, SegmentationHead
from filterkit.filter.predict import PredictStep
from filterkit.filter.structured import StructuredFilter
from filterkit.registry import Registry, default_registry


def _build(registry: Registry, group: str, where: str, component: Any, interface: type, **context: Any) -> Any:
    """Builds one component ``{name, args}`` of ``group`` and checks that it implements ``interface`` and has the
    attributes the interface declares."""
    named = f"plugin {component.name!r} of group 'filterkit.{group}'"
    plugin = f"{where}: {named}"
    try:
        built = registry.build(group, component.name, component.args, **context)
    except FilterkitError as exc:  # the plugin's own, e.g. of a component it builds: it may not know its field
        if where not in str(exc):
            exc.add_note(f"(in {where}, when {named} was built)")
        raise
    except Exception as exc:  # the plugin's own check of its arguments or of the features it is sized from
        raise PluginLoadError(f"{plugin} cannot be built with these arguments: {type(exc).__name__}: {exc}") from exc
    if not isinstance(built, interface):
        raise PluginLoadError(f"{plugin} built a {type(built).__name__}, which is not a "
                              f"{interface.__module__}.{interface.__name__}")
    missing = [name for name in getattr(interface, "__annotations__", {}) if not hasattr(built, name)]
    if missing:
        raise PluginLoadError(f"{plugin} built a {type(built).__name__} without {', '.join(missing)}, which every "
                              f"{interface.__name__} has (docs/plugins.md)")
    return built


def build_filter(spec: BaseModel, registry: Registry | None = None) -> StructuredFilter:
    """The filter a recipe's ``model`` section describes (``load_recipe(path).model``).

    Every head is sized from the encoder's declared :class:`~filterkit.filter.interfaces.FeatureInfo`. The weights
    are channels-last: the convolutions run faster so on the GPU (with autocast) and on the CPU (a stage-1 step of
    the synthetic recipe 0.222 s against 0.249 s, docs/training.md, "Devices").

    Args:
        spec: the validated ``model`` section.
        registry: where plugins are looked up (the default registry when None).

    Raises:
        PluginLoadError: a plugin cannot be loaded or built, or does not implement its interface (the backbone's
            ``feature_info`` no :class:`~filterkit.filter.interfaces.FeatureInfo`).
        FilterkitError: a predict step needs a part the recipe does not give (e.g. ``ego`` without a depth head).
    """
    registry = registry or default_registry()
    encoder = _build(registry, "backbones", "model.backbone", spec.backbone, ImageEncoder)
    try:
        info = check_feature_info(encoder)
    except PluginOutputError as exc:
        raise PluginLoadError(f"model.backbone: plugin {spec.backbone.name!r} of group 'filterkit.backbones': "
                              f"{exc}") from None
    optional = {
        "depth_decoder": ("depth_heads", "model.depth_head", spec.depth_head, DepthHead),
        "pose_head": ("pose_heads", "model.pose_head", spec.pose_head, PoseHead),
        "residual_flow_decoder": ("flow_heads", "model.flow_head", spec.flow_head, FlowHead),
    }
    parts = {key: None if c is None else _build(registry, g, w, c, i, feature_info=info)
             for key, (g, w, c, i) in optional.items()}
    model = StructuredFilter(
        image_encoder=encoder,
        segmentation_decoder=_build(registry, "seg_heads", "model.seg_head", spec.seg_head, SegmentationHead,
                                    feature_info=info, num_classes=spec.num_classes),
        feature_fusion=_build(registry, "fusions", "model.fusion", spec.fusion, Fusion, feature_info=info),
        predict_steps=[_build(registry, "predict_steps", f"model.predict.{i}", s, PredictStep)
                       for i, s in enumerate(spec.predict)],
        num_classes=spec.num_classes,
        min_depth=spec.min_depth,
        max_depth=spec.max_depth,
        skip_memory=spec.skip_memory,
        **parts,
    )
    return channels_last(model)


def build_teacher(component: Any, where: str, registry: Registry | None = None) -> FlowTeacher:
    """A recipe's flow teacher ``{name, args}`` at the field ``where`` (``stages.N.flow_teacher``,
    ``eval.flow_teacher``), checked to be a :class:`~filterkit.filter.interfaces.FlowTeacher`, in eval mode with no
    parameter requiring a gradient (a teacher is never trained).

    Raises:
        PluginLoadError: the plugin cannot be loaded or built, or is no ``FlowTeacher``.
        RecipeError: the plugin's own error (e.g. a missing weights file), said at the section that holds ``where``
            (``stages.N``, ``eval``), whose line in the recipe a caller that knows the file gives it
            (:meth:`~filterkit.errors.RecipeError.located`).
    """
    section = where.rpartition(".")[0]
    try:
        teacher = _build(registry or default_registry(), "flow_teachers", where, component, FlowTeacher)
    except RecipeError:
        raise
    except FilterkitError as exc:
        if exc.user_message().startswith(section):  # said at its field already
            raise
        raise RecipeError([RecipeIssue(None, None, section, exc.user_message())]) from exc
    return teacher.eval().requires_grad_(False)


def _contiguous_input(conv: nn.Conv2d, inputs: tuple[Tensor, ...]) -> tuple[Tensor, ...]:
    return (inputs[0].contiguous(), *inputs[1:])


def channels_last(model: nn.Module) -> nn.Module:
    """``model`` with channels-last weights, but for its strided 1x1 convolutions of fewer than 8 input channels
    per group, which keep contiguous weights and read contiguous inputs: the CPU backward of such a convolution in
    channels-last (oneDNN's, torch 2.14.1) corrupts the heap on the project's AMD EPYC machine whose kernels are
    AVX2 (RAFT's downsampling shortcut with 4 channels crashed the tiny recipe's stage 2; docs/training.md)."""
    model = model.to(memory_format=torch.channels_last)
    for conv in model.modules():
        if (isinstance(conv, nn.Conv2d) and conv.kernel_size == (1, 1) and conv.stride != (1, 1)
                and conv.in_channels // conv.groups < 8):
            conv.weight.data = conv.weight.data.clone(memory_format=torch.contiguous_format)
            conv.register_forward_pre_hook(_contiguous_input)
    return model
