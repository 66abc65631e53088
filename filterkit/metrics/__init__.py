"""Stateful meters of the paper's evaluation: ``update(...)`` per batch, ``compute()`` for the scores.

See ``docs/metrics.md`` for the protocols and how they compare to the published scripts.
"""

from filterkit.metrics.depth import DEPTH_MEASURES, DepthMetrics, constant_depth, depth_errors, layout_prior
from filterkit.metrics.miou import MeanIoU, class_iou, confusion_matrix
from filterkit.metrics.motion import (
    FlowEPE,
    RelativePoseError,
    pose_errors,
    relative_poses,
    translation_error_parts,
    trivial_poses,
)
from filterkit.metrics.temporal import TemporalConsistency, occlusion_mask

__all__ = [
    "DEPTH_MEASURES",
    "DepthMetrics",
    "FlowEPE",
    "MeanIoU",
    "RelativePoseError",
    "TemporalConsistency",
    "class_iou",
    "confusion_matrix",
    "constant_depth",
    "depth_errors",
    "layout_prior",
    "occlusion_mask",
    "pose_errors",
    "relative_poses",
    "translation_error_parts",
    "trivial_poses",
]
