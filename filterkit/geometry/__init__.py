"""Camera geometry of MCDS-VSS: poses, pinhole projection and the forward / backward warps.

Conventions are in ``docs/geometry.md``.
"""

from filterkit.geometry.camera import (
    backproject,
    crop_intrinsics,
    flip_intrinsics,
    pixel_grid,
    project,
    scale_intrinsics,
)
from filterkit.geometry.depth import disp_to_depth
from filterkit.geometry.pose import (
    compose,
    euler_to_rotation,
    invert_pose,
    pose_mat_to_vec,
    pose_vec_to_mat,
    rotation_to_euler,
    vehicle_pose_vec,
)
from filterkit.geometry.warp import backward_warp, flow_into_warped, forward_warp, resize_flow, rigid_flow

__all__ = [
    "backproject",
    "backward_warp",
    "compose",
    "crop_intrinsics",
    "disp_to_depth",
    "euler_to_rotation",
    "flip_intrinsics",
    "flow_into_warped",
    "forward_warp",
    "invert_pose",
    "pixel_grid",
    "pose_mat_to_vec",
    "pose_vec_to_mat",
    "project",
    "resize_flow",
    "rigid_flow",
    "rotation_to_euler",
    "scale_intrinsics",
    "vehicle_pose_vec",
]
