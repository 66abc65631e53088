"""timm feature extractors for the backbone plugins, built offline.

Weights come from a local file only (``pretrained_cfg_overlay=dict(file=...)``, the way timm loads a file into a
``features_only`` model); without one the network is randomly initialised. Nothing is downloaded.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import timm
from timm.models import load_state_dict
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
        CheckpointError: ``weights`` is given but is not a file, cannot be read, or lacks weights of the model.
    """
    if weights is None:
        return timm.create_model(model, pretrained=False, features_only=True, **kwargs)
    path = Path(weights).expanduser()
    if not path.is_file():
        raise CheckpointError(f"{field}: weights file {str(path)!r} does not exist (download the timm weights of "
                              f"{model!r} once and give their local path, or set it to null for random init)")
    try:
        state = load_state_dict(str(path))
        network = timm.create_model(model, pretrained=True, features_only=True,
                                    pretrained_cfg_overlay={"file": str(path)}, **kwargs)
    except Exception as exc:  # not a state dict, or one timm cannot load into the model
        raise CheckpointError(f"{field}: {str(path)!r} cannot be read as the weights of the timm model {model!r} "
                              f"({type(exc).__name__}: {exc})") from exc
    # timm loads a features_only model non-strictly: weights of another model (or prefixed keys) would be ignored
    expected = [k for k in network.state_dict() if not k.endswith("num_batches_tracked")]
    missing = [k for k in expected if k not in state]
    if missing:
        raise CheckpointError(f"{field}: {str(path)!r} holds no weights for {len(missing)} of the {len(expected)} "
                              f"tensors of the timm model {model!r} (e.g. {missing[0]!r}; the file's keys begin with "
                              f"{next(iter(state), None)!r}): not the weights of this model")
    return network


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
