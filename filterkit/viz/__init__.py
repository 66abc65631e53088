"""Pictures of a filter at work: colours for labels, depth, flow and the update gate, panels and point clouds."""

from filterkit.viz.colorize import (
    colorize_depth,
    colorize_flow,
    colorize_gate,
    colorize_labels,
    overlay_labels,
    to_uint8_image,
)
from filterkit.viz.palette import palette_lut
from filterkit.viz.panels import comparison_panel, stage_panel, tile_images
from filterkit.viz.pointcloud import point_cloud, write_ply

__all__ = [
    "colorize_depth",
    "colorize_flow",
    "colorize_gate",
    "colorize_labels",
    "comparison_panel",
    "overlay_labels",
    "palette_lut",
    "point_cloud",
    "stage_panel",
    "tile_images",
    "to_uint8_image",
    "write_ply",
]
