"""timm feature extractors for the backbone plugins, built offline.

Weights come from a local file only (``pretrained_cfg_overlay=dict(file=...)``, the way timm loads a file into a
``features_only`` model); without one the network is randomly initialised. Nothing is downloaded.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import timm
from pydantic import AfterValidator
from torch import nn

from filterkit.errors import CheckpointError, close_matches


def _known_model(name: str) -> str:
    if not timm.is_model(name):
        hint = close_matches(name, timm.list_models())
        raise ValueError(f"unknown timm model {name!r}" + (f"; did you mean {' or '.join(map(repr, hint))}?" if hint
                                                            else "; `timm.list_models()` lists the known ones"))
    return name


#: A timm model name, checked when the recipe is validated.
TimmModel = Annotated[str, AfterValidator(_known_model)]


def create_features(model: str, weights: Path | None, *, field: str, **kwargs) -> nn.Module:
    """``timm.create_model(model, features_only=True, **kwargs)``, with weights from a local file or none.

    Args:
        model: timm model name.
        weights: a weights file (``.pth``/``.safetensors`` of the timm model), or None for random initialisation.
        field: the recipe field that gave ``weights``, for the error message.
        **kwargs: passed to ``timm.create_model`` (``out_indices``, ``output_stride``, ...).

    Raises:
        CheckpointError: ``weights`` is given but is not a file.
    """
    if weights is None:
        return timm.create_model(model, pretrained=False, features_only=True, **kwargs)
    path = Path(weights).expanduser()
    if not path.is_file():
        raise CheckpointError(f"{field}: weights file {str(path)!r} does not exist (download the timm weights of "
                              f"{model!r} once and give their local path, or set it to null for random init)")
    return timm.create_model(model, pretrained=True, features_only=True,
                             pretrained_cfg_overlay={"file": str(path)}, **kwargs)


def output_positions(features: nn.Module, levels: tuple[int, ...], name: str) -> tuple[int, ...]:
    """Where each of ``levels`` (the ``out_indices`` a features model was built with) comes out of it: the model
    returns its levels in network order, whatever the order of ``out_indices`` (its ``feature_info`` follows them).

    Raises:
        ValueError: two of ``levels`` name one feature level.
    """
    absolute = [level % len(features.feature_info.info) for level in levels]
    if len(set(absolute)) != len(levels):
        raise ValueError(f"backbone {name}: its feature levels must be distinct, got {levels}")
    return tuple(sorted(absolute).index(a) for a in absolute)
