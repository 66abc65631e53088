"""The structured filter: interfaces, state, predict steps, fusions, the filter itself and its builder.

Names are imported on first use (PEP 562), so that ``filterkit.filter.paper_modules``, which the recipe schema
reads, does not import torch and the geometry.
"""

from importlib import import_module

_EXPORTS = {
    "build_filter": "build",
    "Fusion": "fuse",
    "FusionResult": "fuse",
    "DepthHead": "interfaces",
    "FeatureInfo": "interfaces",
    "FlowHead": "interfaces",
    "FlowTeacher": "interfaces",
    "ImageEncoder": "interfaces",
    "PoseHead": "interfaces",
    "SegmentationHead": "interfaces",
    "PAPER_MODULES": "paper_modules",
    "Prediction": "predict",
    "PredictResult": "predict",
    "PredictStep": "predict",
    "Depth": "state",
    "EgoMotion": "state",
    "Features": "state",
    "FilterState": "state",
    "StepOutputs": "state",
    "StructuredFilter": "structured",
    "PAPER_PARAMETERS": "summary",
    "format_parameters": "summary",
    "module_parameters": "summary",
}

__all__ = [
    "PAPER_MODULES",
    "PAPER_PARAMETERS",
    "Depth",
    "DepthHead",
    "EgoMotion",
    "FeatureInfo",
    "Features",
    "FilterState",
    "FlowHead",
    "FlowTeacher",
    "Fusion",
    "FusionResult",
    "ImageEncoder",
    "PoseHead",
    "PredictResult",
    "PredictStep",
    "Prediction",
    "SegmentationHead",
    "StepOutputs",
    "StructuredFilter",
    "build_filter",
    "format_parameters",
    "module_parameters",
]


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'filterkit.filter' has no attribute {name!r}")
    return getattr(import_module(f"filterkit.filter.{_EXPORTS[name]}"), name)
