"""Losses of MCDS-VSS, each a plain function citing the paper's equation it implements."""

from filterkit.losses.flow import flow_distillation_loss
from filterkit.losses.masked import masked_mean
from filterkit.losses.photometric import (
    matched_gain,
    min_reprojection_error,
    min_reprojection_loss,
    photometric_error,
    ssim,
)
from filterkit.losses.segmentation import segmentation_loss
from filterkit.losses.smoothness import edge_aware_smoothness
from filterkit.losses.temporal import temporal_consistency_loss

__all__ = [
    "edge_aware_smoothness",
    "flow_distillation_loss",
    "masked_mean",
    "matched_gain",
    "min_reprojection_error",
    "min_reprojection_loss",
    "photometric_error",
    "segmentation_loss",
    "ssim",
    "temporal_consistency_loss",
]
