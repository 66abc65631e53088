"""The structured filter of MCDS-VSS (paper, section 3 and appendix "MCDS-VSS Filter").

Per frame ``x_t``, with scene state ``s``, camera state ``c`` and image features ``h``::

    h_t = E(x_t)                                                    image encoder
    c_t = U(E_mot(h_{t-1}, h_t), c_{t-1});  T_{t-1->t} = D_ego(c_t)  ego-motion filter (eq. 6)       } predict
    s_ego = F_fwd(s_{t-1}, D(s_{t-1}), T_{t-1->t}, K)                ego-motion compensation (eq. 1)  } step ego
    Delta_t = D_flow(s_ego, h_t);  s_full = warp(s_ego, Delta_t)     object-motion compensation       } step object
    u = sigmoid(Conv_s(s_full) + Conv_h(h_t) + b)                    feature fusion (eqs. 7-8)
    s_t = u * s_full + (1 - u) * h_t
    y_t = D_seg(s_t)                                                 segmentation decoder

With ``skip_memory`` (not in the paper) the decoder's skips are filtered too: ``k_t = m v M(k_{t-1}) + (1 - m v)
skip_t``, ``M`` the predict steps' motion applied to the previous filtered skip (``PredictResult.move``), ``v`` its
coverage, and ``y_t = D_seg(s_t, k_t)``.

The predict steps and the fusion are plugins (the recipe's ``model.predict`` list and ``model.fusion``), so the
ablations of the paper's table "filter designs" are recipes. The first frame is segmented directly, ``s_1 = h_1``
and ``c_1 = 0`` (appendix).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from contextlib import contextmanager
from dataclasses import replace

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from filterkit.errors import FilterkitError
from filterkit.filter.contracts import (
    check_disparity,
    check_features,
    check_flow,
    check_intermediates,
    check_logits,
    check_pose,
    check_returned,
    check_state,
)
from filterkit.filter.frame_size import frame_size_problem
from filterkit.filter.fuse import Fusion, FusionResult
from filterkit.filter.interfaces import DepthHead, FlowHead, ImageEncoder, PoseHead, SegmentationHead
from filterkit.filter.predict import Move, Prediction, PredictStep, apply_moves, run_predict_steps
from filterkit.filter.state import Depth, EgoMotion, Features, FilterState, StepOutputs
from filterkit.geometry import disp_to_depth, pose_vec_to_mat, scale_intrinsics
from filterkit.geometry.shapes import check_shape

@contextmanager
def running_statistics_kept(module: nn.Module):
    """A context in which the BatchNorm layers of ``module`` that train normalise by the batch's statistics, as
    they do in training, but leave their running statistics (what inference normalises by) as they are."""
    tracking = [m for m in module.modules()
                if isinstance(m, nn.modules.batchnorm._BatchNorm) and m.training and m.track_running_stats]
    for m in tracking:
        m.track_running_stats = False
    try:
        yield
    finally:
        for m in tracking:
            m.track_running_stats = True


#: Recipe key of each optional filter part, for the messages of a filter that lacks one.
RECIPE_KEYS = {"depth_decoder": "depth_head", "pose_head": "pose_head", "residual_flow_decoder": "flow_head"}
#: The parts every filter has.
ALWAYS_PRESENT = ("image_encoder", "segmentation_decoder", "feature_fusion")


class StructuredFilter(nn.Module):
    """MCDS-VSS: image encoder, predict steps, fusion and segmentation decoder, run online frame by frame.

    Args:
        image_encoder: ``E``.
        segmentation_decoder: ``D_seg``.
        feature_fusion: the fusion of the predicted state with ``h_t``.
        depth_decoder: ``D_depth``, or None.
        pose_head: motion encoder + motion update + ego-motion decoder, or None.
        residual_flow_decoder: ``D_flow``, or None.
        predict_steps: run in order at every frame after the first.
        num_classes: ``K`` of the logits.
        min_depth: ``D_min`` of the disparity-to-depth map, metres.
        max_depth: ``D_max``, metres.
        skip_memory: ``m`` in ``[0, 1)``: the share of the decoder's skips taken from the previous frame's, moved by
            the predict steps (0: the current frame's skips alone, as in the paper; a filter without predict steps
            has nothing to move them with and ignores it).

    Example:
        >>> model = build_filter(load_recipe("recipes/synthetic/tiny.yaml").model)  # doctest: +SKIP
        >>> out, state = model.init(frames[:, 0], K)                                 # doctest: +SKIP
        >>> for t in range(1, T):                                                    # doctest: +SKIP
        ...     out, state = model.step(frames[:, t], K, state)
    """

    def __init__(
        self,
        *,
        image_encoder: ImageEncoder,
        segmentation_decoder: SegmentationHead,
        feature_fusion: Fusion,
        depth_decoder: DepthHead | None = None,
        pose_head: PoseHead | None = None,
        residual_flow_decoder: FlowHead | None = None,
        predict_steps: Sequence[PredictStep] = (),
        num_classes: int = 19,
        min_depth: float = 0.1,
        max_depth: float = 100.0,
        skip_memory: float = 0.0,
    ):
        super().__init__()
        self.image_encoder = image_encoder
        self.depth_decoder = depth_decoder
        self.pose_head = pose_head
        self.residual_flow_decoder = residual_flow_decoder
        self.predict_steps = nn.ModuleList(predict_steps)
        self.feature_fusion = feature_fusion
        self.segmentation_decoder = segmentation_decoder
        self.num_classes = num_classes
        self.min_depth = min_depth
        self.max_depth = max_depth
        self.stride = image_encoder.feature_info.stride
        self.skip_memory = skip_memory if self.predict_steps else 0.0  # nothing moves the skips without steps
        for step in self.predict_steps:
            for part in step.requires:
                if part not in (*RECIPE_KEYS, *ALWAYS_PRESENT):
                    raise FilterkitError(f"model.predict: step {type(step).__name__} requires {part!r}, which is no "
                                         f"part of a filter; its parts: {', '.join((*RECIPE_KEYS, *ALWAYS_PRESENT))}")
                if getattr(self, part) is None:
                    raise FilterkitError(f"model.predict: step {type(step).__name__} needs the filter's {part}; "
                                         f"add model.{RECIPE_KEYS[part]} to the recipe")

    def paper_modules(self) -> dict[str, nn.Module]:
        """The paper's learnable modules present in this filter, by their ``PAPER_MODULES`` names."""
        modules = {"image_encoder": self.image_encoder}
        if self.pose_head is not None:
            modules.update(motion_encoder=self.pose_head.motion_encoder, motion_update=self.pose_head.motion_update,
                           ego_motion_decoder=self.pose_head.ego_motion_decoder)
        if self.depth_decoder is not None:
            modules["depth_decoder"] = self.depth_decoder
        if self.residual_flow_decoder is not None:
            modules["residual_flow_decoder"] = self.residual_flow_decoder
        modules.update(feature_fusion=self.feature_fusion, segmentation_decoder=self.segmentation_decoder)
        return modules

    def _part(self, name: str) -> nn.Module:
        part = getattr(self, name)
        if part is None:
            raise FilterkitError(f"this filter has no {name}: add model.{RECIPE_KEYS[name]} to the recipe")
        return part

    # --- the modules, one function each -----------------------------------------------------------------------

    def encode(self, images: Tensor) -> Features:
        """``h_t = E(x_t)``.

        Args:
            images: ``(B, 3, H, W)`` RGB in ``[0, 1]``, ``H`` and ``W`` divisible by :attr:`stride`.
        """
        _, _, H, W = check_shape("images", images, "B 3 H W")
        problem = frame_size_problem((H, W), self.stride)
        if problem:
            raise ValueError(f"images of {problem}")
        features = check_features(self.image_encoder, self.image_encoder(images), images)
        return replace(features, image_size=(H, W), image=images)

    def decode_segmentation(self, scene: Tensor, features: Features) -> Tensor:
        """``y = D_seg(s)``, with the skips of ``features`` (the current frame's); ``(B, K, H, W)`` logits."""
        logits = check_logits(self.segmentation_decoder, self.segmentation_decoder(scene, features.skips), scene,
                              self.num_classes)
        if tuple(logits.shape[-2:]) != features.image_size:
            logits = F.interpolate(logits, size=features.image_size, mode="bilinear", align_corners=False)
        return logits

    def estimate_depth(self, scene: Tensor, features: Features, strides: Iterable[int] | None = None) -> Depth:
        """Disparity ``sigma`` and depth ``D`` of a scene state (paper: ``1/D = 1/D_min + (1/D_max - 1/D_min) sigma``).

        Args:
            scene: ``(B, C, h, w)`` scene state or features.
            features: the features of the frame the scene belongs to (their skips, for a U-Net depth decoder).
            strides: the strides to compute, e.g. ``(self.stride,)`` for the ego warp or ``(1,)`` for the
                full-resolution photometric loss; None for every stride the depth decoder has (multi-scale).

        Returns:
            ``Depth`` with ``disp`` and ``depth`` keyed by stride, ``(B, 1, H/stride, W/stride)``.
        """
        head: DepthHead = self._part("depth_decoder")
        strides = head.strides if strides is None else tuple(strides)
        image_size = tuple(n * self.stride for n in scene.shape[-2:])
        disp = check_disparity(head, head(scene, strides, features.skips), strides, scene, image_size)
        return Depth(disp, {s: disp_to_depth(d, self.min_depth, self.max_depth) for s, d in disp.items()})

    def estimate_ego_motion(self, previous: Features, current: Features,
                            camera_state: Tensor | None = None) -> EgoMotion:
        """``c_t = U(E_mot(h_{t-1}, h_t), c_{t-1})``, ``T_{t-1 -> t} = D_ego(c_t)`` (eq. 6) from the features of frames
        ``t-1`` and ``t`` (:meth:`encode`); ``c = None`` is zeros."""
        head = self._part("pose_head")
        vec, camera = check_pose(head, head(previous, current, camera_state), current.h)
        return EgoMotion(vec, pose_vec_to_mat(vec), camera)

    def estimate_residual_flow(self, source: Tensor, target: Tensor) -> Tensor:
        """``Delta_t = D_flow(s_ego, h_t)``: ``(B, 2, h, w)`` pixels, ``warp(s_ego, Delta_t) ~ h_t``; for a decoder
        that reads pixels (``FlowHead.reads_pixels``) ``D_flow(x^_t, x_t)``, on the decoder's own grid."""
        head = self._part("residual_flow_decoder")
        return check_flow(head, head(source, target), source)

    # --- the filter ---------------------------------------------------------------------------------------------

    def init(self, frame: Tensor, K: Tensor, decode_segmentation: bool = True) -> tuple[StepOutputs, FilterState]:
        """The first frame: segmented directly, ``s_1 = h_1``, ``c_1 = 0`` (appendix "MCDS-VSS Filter").

        Args:
            frame: ``(B, 3, H, W)``.
            K: ``(B, 3, 3)`` intrinsics of ``frame``.
            decode_segmentation: as in :meth:`step`.
        """
        check_shape("K", K, "B 3 3")
        features = self.encode(frame)
        logits = self.decode_segmentation(features.h, features) if decode_segmentation else None
        return StepOutputs(logits=logits, state=features.h, features=features), FilterState(features.h, features)

    def step(
        self, frame: Tensor, K: Tensor, state: FilterState, *, decode_segmentation: bool = True,
        decode_propagated: bool = True, decode_ego: bool = False
    ) -> tuple[StepOutputs, FilterState]:
        """One filter step at a frame after the first.

        Args:
            frame: ``(B, 3, H, W)`` frame ``x_t``.
            K: ``(B, 3, 3)`` intrinsics of ``frame``; scaled to the state grid here.
            state: the state after frame ``t-1``.
            decode_segmentation: decode the fused state (``logits``; the decoder's skips are filtered only for
                it). Training stages whose terms read no segmentation leave it out.
            decode_propagated: also decode the predicted state (``logits_propagated``, for ``L_TC``).
            decode_ego: also decode ``s_ego`` (``logits_ego``, the appendix figure "effect of each stage").

        Returns:
            The step's outputs (logits and every intermediate) and the state after frame ``t``.
        """
        features = self.encode(frame)  # h_t = E(x_t)
        H, W = features.image_size
        h, w = features.h.shape[-2:]
        K_state = scale_intrinsics(K, w / W, h / H)
        predicted, intermediates, moves = run_predict_steps(
            self.predict_steps, self, Prediction(state, features, K_state, state.scene, state.camera)
        )
        skips = self._filtered_skips(state, features, moves) if self.skip_memory and decode_segmentation else None
        fused = self.feature_fusion(predicted.scene, features.h)  # s_t = u * s_full + (1 - u) * h_t
        check_returned(self.feature_fusion, "fusion", fused, FusionResult)
        check_intermediates(self.feature_fusion, "fusion", fused.intermediates, features.h, features.image_size)
        check_state(self.feature_fusion, "fusion", fused.state, features.h)
        decoded = features if skips is None else replace(features, skips=skips)
        out = StepOutputs(
            logits=self.decode_segmentation(fused.state, decoded) if decode_segmentation else None,  # D_seg(s_t, k_t)
            state=fused.state,
            features=features,
            **{**intermediates, **fused.intermediates},
        )
        if decode_propagated and len(self.predict_steps):
            with running_statistics_kept(self.segmentation_decoder):  # only y_t's decoding is seen at inference
                out.logits_propagated = self.decode_segmentation(predicted.scene, features)
            out.propagated_valid = self._propagated_coverage(moves, predicted.scene)
        if decode_ego and out.ego_warped is not None:
            out.logits_ego = self.decode_segmentation(out.ego_warped, features)
        return out, FilterState(fused.state, features, predicted.camera, skips)

    @staticmethod
    def _propagated_coverage(moves: tuple[Move | None, ...], scene: Tensor) -> Tensor | None:
        """``(B, 1, h, w)`` where the predicted state holds a moved point of ``s_{t-1}`` (``propagated_valid``)."""
        if any(move is None for move in moves):
            return None
        with torch.no_grad():
            return apply_moves(moves, torch.ones_like(scene[:, :1]))[1]

    def _filtered_skips(self, state: FilterState, features: Features, moves: tuple[Move | None, ...]
                       ) -> tuple[Tensor, ...]:
        """``k_t = m v M(k_{t-1}) + (1 - m v) skip_t`` for each skip map (``skip_memory`` ``m``)."""
        unable = [type(step).__name__ for step, move in zip(self.predict_steps, moves) if move is None]
        if unable:
            raise FilterkitError(f"model.skip_memory: predict step(s) {unable} cannot move the decoder's skips "
                                 "(their PredictResult.move is None)")
        previous = state.features.skips if state.skips is None else state.skips
        filtered = []
        for k, current in zip(previous, features.skips):
            k, coverage = apply_moves(moves, k)
            memory = self.skip_memory * coverage
            filtered.append(memory * k + (1 - memory) * current)
        return tuple(filtered)

    def forward(self, images: Tensor, K: Tensor, **decode: bool) -> list[StepOutputs]:
        """Unrolls the filter over a clip (training): :meth:`init` on the first frame, :meth:`step` on the others.

        Args:
            images: ``(B, T, 3, H, W)``.
            K: ``(B, 3, 3)`` intrinsics of the frames.
            **decode: ``decode_segmentation`` / ``decode_propagated`` / ``decode_ego`` of :meth:`step`.

        Returns:
            ``T`` step outputs.
        """
        check_shape("images", images, "B T 3 H W")
        out, state = self.init(images[:, 0], K, decode.get("decode_segmentation", True))
        outputs = [out]
        for t in range(1, images.shape[1]):
            out, state = self.step(images[:, t], K, state, **decode)
            outputs.append(out)
        return outputs
