"""What the filter carries from frame to frame and what one step of it produces.

Shapes: ``B`` batch, ``C`` channels of the features ``h`` and of the scene state ``s``, ``H x W`` the input frame,
``h x w = H/stride x W/stride`` the grid of the state (paper notation: ``h_t`` image features, ``s_t`` scene state,
``c_t`` camera state, ``T_{t-1 -> t}`` ego-motion, ``Delta_t`` residual flow, ``u`` update gate).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from torch import Tensor


@dataclass
class Features:
    """The image encoder's view of one frame, ``h_t``.

    Attributes:
        h: ``(B, C, h, w)`` features at the state's stride; the scene state has the same shape.
        skips: higher-resolution features the segmentation decoder may use (DeepLabV3+'s low-level features
            ``(B, C_low, H/4, W/4)``); empty for decoders that need none.
        image_size: ``(H, W)`` of the frame, the size logits are returned at.
        image: ``(B, 3, H, W)`` the frame ``x_t`` itself, for heads that also read pixels (a pose head's pixel
            input); the filter sets it, encoders leave it None.
    """

    h: Tensor
    skips: tuple[Tensor, ...] = ()
    image_size: tuple[int, int] = (0, 0)
    image: Tensor | None = None


@dataclass
class Depth:
    """Disparity and depth of a scene state at one or more strides (paper, depth decoder and its eq. for ``D``).

    Attributes:
        disp: stride -> ``(B, 1, H/stride, W/stride)`` sigmoid disparity ``sigma`` in ``[0, 1]``.
        depth: the same strides -> depth ``disp_to_depth(sigma, D_min, D_max)``, in the model's unit (metres
            where the training fixed the scale; a self-supervised model's is its own, docs/online.md "Scale").
    """

    disp: dict[int, Tensor]
    depth: dict[int, Tensor]


@dataclass
class EgoMotion:
    """The camera motion between two frames and the camera state after it (paper, "Ego-Motion Filter").

    Attributes:
        vec: ``(B, 6)`` ``[tx, ty, tz, rx, ry, rz]`` of ``T_{t-1 -> t}`` (the depth's unit, radians).
        T: ``(B, 4, 4)`` ``T_{t-1 -> t}``, mapping points of camera ``t-1`` to camera ``t``.
        camera: ``(B, C_c, h, w)`` camera state ``c_t``.
    """

    vec: Tensor
    T: Tensor
    camera: Tensor


@dataclass
class FilterState:
    """What the filter remembers between frames.

    Attributes:
        scene: ``(B, C, h, w)`` scene state ``s_{t-1}``.
        features: ``h_{t-1}`` of the previous frame (the motion encoder compares it with ``h_t``).
        camera: ``(B, C_c, h, w)`` camera state ``c_{t-1}``, or None for zeros (the first frame, paper appendix
            "MCDS-VSS Filter", and filters without an ego-motion step).
        skips: the filtered skips ``k_{t-1}`` of a filter with ``skip_memory``, or None (then
            ``features.skips``).
    """

    scene: Tensor
    features: Features
    camera: Tensor | None = None
    skips: tuple[Tensor, ...] | None = None


@dataclass
class StepOutputs:
    """Everything one filter step computed, so each stage can be decoded and looked at.

    Every field is ``(B, ...)`` or None when the step did not compute it (the first frame, an ablation without
    the stage, a decoding that was not asked for).

    Attributes:
        logits: ``(B, K, H, W)`` segmentation logits ``y_t`` decoded from the fused state ``s_t``.
        logits_propagated: ``(B, K, H, W)`` decoded from the predicted state before fusion (``s_full`` for
            MCDS-VSS, ``s_ego`` for geom-only, the flow-warped state for flow-only): the ``y~_t`` of ``L_TC``
            (eq. 10). None when the filter has no predict step.
        logits_ego: ``(B, K, H, W)`` decoded from ``s_ego`` (appendix figure "effect of each stage"), on request.
        depth: ``(B, 1, h, w)`` depth ``D_{t-1}`` of the state the ego step warped, at the state stride (in metres
            up to the one scale a self-supervised model leaves open, docs/online.md "Scale").
        disp: ``(B, 1, h, w)`` its sigmoid disparity.
        warp_depth: ``(B, 1, H, W)`` the same depth on the frame's grid, as the ego step moves maps of the frame's
            size (``PredictResult.move``): the decoder level it decoded (``depth_stride``) as decoded for ``d = 1``,
            resampled in inverse depth otherwise. The ``D(s_{t-1})`` of the ego-warped image ``x^_t``.
        pose_vec: ``(B, 6)`` ego-motion ``T_{t-1 -> t}`` as ``[tx, ty, tz, rx, ry, rz]``.
        pose: ``(B, 4, 4)`` ``T_{t-1 -> t}``.
        residual_flow: ``(B, 2, h', w')`` flow in pixels of the grid its decoder estimates it on (the state grid
            for the paper's decoder, a finer one for a decoder that reads pixels), defined at the pixels of ``t``
            and pointing into the state it warps (resized to the state grid to warp it): the residual (object) flow
            ``Delta_t`` after ego compensation, or the whole optical flow between ``h_{t-1}`` and ``h_t`` in the
            flow-only ablation.
        ego_warped: ``(B, C, h, w)`` ego-compensated state ``s_ego``.
        ego_valid: ``(B, 1, h, w)`` 1 where the forward warp landed a point, 0 in holes.
        flow_source: ``(B, 3, H, W)`` the frame a residual flow decoder that reads pixels compared with ``x_t``:
            ``x_{t-1}`` moved as the steps before it moved the state (``x^_t`` after the ego step); with
            ``flow_source_valid`` ``(B, 1, H, W)``, its coverage.
        object_warped: ``(B, C, h, w)`` state after the flow warp, ``s_full``.
        object_valid: ``(B, 1, h, w)`` 1 where the flow warp sampled inside the grid.
        propagated_valid: ``(B, 1, h, w)`` in [0, 1], where the predicted state (``logits_propagated``'s) holds a
            point of ``s_{t-1}`` (:func:`~filterkit.filter.predict.apply_moves`); None when a predict step cannot
            move other maps (its ``PredictResult.move`` is None).
        update_gate: ``(B, C, h, w)`` ``u`` of the gate fusion (1 keeps the prediction, 0 takes ``h_t``).
        state: ``(B, C, h, w)`` fused scene state ``s_t``.
        features: ``h_t``.
    """

    logits: Tensor | None = None
    logits_propagated: Tensor | None = None
    logits_ego: Tensor | None = None
    depth: Tensor | None = None
    disp: Tensor | None = None
    warp_depth: Tensor | None = None
    pose_vec: Tensor | None = None
    pose: Tensor | None = None
    residual_flow: Tensor | None = None
    ego_warped: Tensor | None = None
    ego_valid: Tensor | None = None
    flow_source: Tensor | None = None
    flow_source_valid: Tensor | None = None
    object_warped: Tensor | None = None
    object_valid: Tensor | None = None
    propagated_valid: Tensor | None = None
    update_gate: Tensor | None = None
    state: Tensor | None = None
    features: Features | None = field(default=None, repr=False)


#: The intermediates a predict step or a fusion may report (tensor fields of :class:`StepOutputs`) and their shapes:
#: ``B C h w`` of the scene state, ``H W`` of the frame, ``*`` any size.
INTERMEDIATE_SHAPES = {
    "depth": "B 1 h w", "disp": "B 1 h w", "warp_depth": "B 1 H W", "pose_vec": "B 6", "pose": "B 4 4",
    "residual_flow": "B 2 * *", "ego_warped": "B C h w", "ego_valid": "B 1 h w", "flow_source": "B 3 H W",
    "flow_source_valid": "B 1 H W", "object_warped": "B C h w", "object_valid": "B 1 h w", "update_gate": "B * h w",
}
INTERMEDIATES = frozenset(INTERMEDIATE_SHAPES)
