"""The meters of one evaluated model and of the trivial references, fed one evaluation sequence at a time.

Per frame ``t`` of a sequence, after the filter has run online over the frames before it:

* segmentation: ``argmax`` of the logits against the labels of annotated frames (:class:`MeanIoU`), and against
  the previous prediction warped by the flow (:class:`TemporalConsistency`);
* depth (ground truth and a depth decoder): the depth of the fused state ``s_t`` decoded at full resolution;
* ego-motion (ground-truth poses and a pose head): ``T_{t-1 -> t}`` of the filter's ego step, or for a filter
  without one, of its pose head on ``(h_{t-1}, h_t)`` from a zero camera state (as in stage 1);
* residual flow (ground-truth flow): the step's residual flow, upsampled to the image, on moving and static
  pixels, against the flow from the ego-warped frame ``x^_t`` (``x_{t-1}`` moved by the step's ego warp, with the
  depth of ``s_{t-1}``) to ``x_t``: the misalignment the ego warp leaves, which the object step is there to undo
  (:func:`~filterkit.geometry.flow_into_warped`, on the pixels whose point of ``x_{t-1}`` is in view and warped into
  the image); beside it a zero flow against the same, and the residual flow
  against the true object motion, which it equals only where depth and camera motion are exact. For a filter
  without ego step (flow-only), against the whole flow.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from filterkit.data.labels import check_class_ids
from filterkit.data.sample import Clip
from filterkit.eval.flows import SequenceFlows
from filterkit.eval.report import per_class
from filterkit.filter.state import Features, StepOutputs
from filterkit.geometry import flow_into_warped, resize_flow, rigid_flow
from filterkit.metrics import (
    DepthMetrics,
    FlowEPE,
    MeanIoU,
    RelativePoseError,
    TemporalConsistency,
    constant_depth,
    relative_poses,
    trivial_poses,
)


@dataclass
class PanelFrame:
    """What one model saw at a frame chosen for the pictures (tensors without batch dimension, on the CPU).

    ``memoryless`` is True for a model whose state is just the current frame's features (the per-frame model).
    """

    image: Tensor
    labels: Tensor
    seg_ego: Tensor | None
    seg_object: Tensor | None
    depth: Tensor | None
    residual_flow: Tensor | None
    update_gate: Tensor | None
    memoryless: bool


def _first(x: Tensor | None) -> Tensor | None:
    return None if x is None else x[0].detach().cpu()


def _labels(logits: Tensor | None) -> Tensor | None:
    return None if logits is None else logits.argmax(1)[0].cpu()


@dataclass
class ModelMeters:
    """Every meter of one model.

    Args:
        num_classes: classes of the segmentation.
        min_depth: lower end of the evaluated depth range (``eval.depth_range``).
        max_depth: upper end.
        tc_options: ``occlusion_mask`` and ``etc_compatible`` of :class:`TemporalConsistency`.
    """

    num_classes: int
    min_depth: float
    max_depth: float
    tc_options: dict[str, bool] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.miou = MeanIoU(self.num_classes)
        self.tc = TemporalConsistency(self.num_classes, **self.tc_options)
        self.depth = DepthMetrics(self.min_depth, self.max_depth)
        self.poses = RelativePoseError()
        self.flow, self.zero_flow, self.object_motion = FlowEPE(), FlowEPE(), FlowEPE()
        self.flow_kind = "residual_flow"

    @torch.no_grad()
    def run_sequence(self, model: nn.Module, clip: Clip, flows: SequenceFlows, panel_at: int | None = None
                     ) -> PanelFrame | None:
        """Runs ``model`` online over ``clip`` (batch of 1) and updates the meters.

        Args:
            model: the filter, in eval mode, on the clip's device.
            clip: one evaluation sequence.
            flows: its flows (:func:`~filterkit.eval.flows.sequence_flows`; without the TC flows its TC is not scored).
            panel_at: a frame index to keep the pictures of (decoding each stage there), or None.

        Returns:
            The pictures of frame ``panel_at``, or None.
        """
        images, K, size = clip.images, clip.K, tuple(clip.images.shape[-2:])
        predicted_poses, panel = [], None
        previous = previous_features = previous_depth = None
        for t in range(images.shape[1]):
            if t == 0:
                out, state = model.init(images[:, 0], K)
            else:
                out, state = model.step(images[:, t], K, state, decode_propagated=t == panel_at,
                                        decode_ego=t == panel_at)
            pred = out.logits.argmax(1)
            if bool(clip.label_mask[0, t]):
                self.miou.update(pred, check_class_ids(clip.labels[:, t], model.num_classes, clip.sequence))
            depth = self._depth(model, out, clip, t, size)
            if t > 0:
                if flows.cur_to_prev[t] is not None:
                    self.tc.update(previous, pred, flows.cur_to_prev[t], flows.prev_to_cur[t])
                predicted_poses.append(self._pose(model, out, previous_features))
                self._flow(out, flows, t, previous_depth, K)
            if t == panel_at:
                panel = self._panel(clip, t, out, pred, depth)
            previous, previous_features, previous_depth = pred, out.features, depth
        if clip.poses is not None and predicted_poses and predicted_poses[0] is not None:
            self.poses.update(torch.stack(predicted_poses, 1).cpu(), relative_poses(clip.poses).cpu())
        return panel

    def _depth(self, model: nn.Module, out: StepOutputs, clip: Clip, t: int, size: tuple[int, int]) -> Tensor | None:
        if model.depth_decoder is None:
            return None
        depth = model.estimate_depth(out.state, out.features, strides=(1,)).depth[1]
        if tuple(depth.shape[-2:]) != size:
            depth = F.interpolate(depth, size=size, mode="bilinear", align_corners=False)
        if clip.depth is not None:
            self.depth.update(depth.cpu(), clip.depth[:, t].cpu())
        return depth

    @staticmethod
    def _pose(model: nn.Module, out: StepOutputs, previous_features: Features) -> Tensor | None:
        if out.pose is not None:
            return out.pose
        if model.pose_head is None:
            return None
        return model.estimate_ego_motion(previous_features, out.features).T

    def _flow(self, out: StepOutputs, flows: SequenceFlows, t: int, previous_depth: Tensor | None, K: Tensor) -> None:
        if out.residual_flow is None or flows.gt_flow[t] is None:
            return
        target, moving = flows.gt_flow[t], flows.gt_moving[t].cpu()
        pred = resize_flow(out.residual_flow.float(), tuple(target.shape[-2:])).cpu()
        self.flow_kind = "residual_flow" if out.ego_warped is not None else "optical_flow"
        displacement = torch.zeros_like(target)  # flow-only: the flow from x_{t-1} itself
        if out.ego_warped is not None:  # the true object motion, defined where the pixel's source is in view
            in_view = flow_into_warped(target, displacement)[1].cpu() > 0  # no displacement: the source is x_{t-1}
            self.object_motion.update(pred, flows.gt_residual[t].cpu(), moving, in_view)
            depth = out.warp_depth if out.warp_depth is not None else previous_depth  # the depth that moved x^_t
            displacement = rigid_flow(depth.float(), out.pose.float(), K)
        target, valid = flow_into_warped(target, displacement)  # scored where the pixel's source is in view
        valid = valid.cpu() > 0
        self.flow.update(pred, target.cpu(), moving, valid)
        self.zero_flow.update(torch.zeros_like(pred), target.cpu(), moving, valid)

    @staticmethod
    def _panel(clip: Clip, t: int, out: StepOutputs, pred: Tensor, depth: Tensor | None) -> PanelFrame:
        has_object = out.object_warped is not None
        return PanelFrame(
            image=clip.images[0, t].cpu(), labels=pred[0].cpu(), seg_ego=_labels(out.logits_ego),
            seg_object=_labels(out.logits_propagated) if has_object else None, depth=_first(depth),
            residual_flow=_first(out.residual_flow), update_gate=_first(out.update_gate),
            memoryless=torch.equal(out.state, out.features.h))

    def results(self) -> dict[str, Any]:
        """The scores: ``segmentation``, ``temporal_consistency`` and, where measured, ``depth``, ``ego_motion``,
        ``residual_flow`` (or ``optical_flow`` for a flow-only filter), with the scores of a zero flow against the
        same (``zero``) and, for the residual flow, against the true object motion (``object_motion``)."""
        seg, tc = self.miou.compute(), self.tc.compute()
        out: dict[str, Any] = {
            "segmentation": {**seg, "iou": per_class(seg["iou"])},
            "temporal_consistency": {**tc, "tc_per_class": per_class(tc["tc_per_class"])},
        }
        if self.depth.images:
            out["depth"] = self.depth.compute()
        if self.poses.pairs:
            out["ego_motion"] = self.poses.compute()
        if self.flow.counts["moving"] + self.flow.counts["static"]:
            out[self.flow_kind] = {**self.flow.compute(), "zero": self.zero_flow.compute()}
            if self.object_motion.counts["moving"] + self.object_motion.counts["static"]:
                out[self.flow_kind]["object_motion"] = self.object_motion.compute()
        return out


@dataclass
class References:
    """The trivial references of the measures with ground truth: the layout prior and a constant depth map, and the
    identity rotation with constant forward motion (a zero residual flow is scored per model, against the residual
    its own ego warp leaves).

    Args:
        prior: ``(1, H, W)`` layout prior (per-pixel median training depth), or None.
        min_depth: lower end of the evaluated depth range.
        max_depth: upper end.
    """

    prior: Tensor | None
    min_depth: float
    max_depth: float

    def __post_init__(self) -> None:
        self.prior_depth = DepthMetrics(self.min_depth, self.max_depth)
        self.constant_depth = DepthMetrics(self.min_depth, self.max_depth)
        self.trivial_poses = RelativePoseError()

    @torch.no_grad()
    def update(self, clip: Clip) -> None:
        """Scores the references on one evaluation sequence."""
        if clip.depth is not None:
            for t in range(clip.depth.shape[1]):
                gt = clip.depth[:, t].cpu()
                self.constant_depth.update(constant_depth(gt), gt)
                if self.prior is not None:
                    self.prior_depth.update(self.prior[None].expand_as(gt), gt)
        if clip.poses is not None:
            gt_poses = relative_poses(clip.poses).cpu()
            self.trivial_poses.update(trivial_poses(gt_poses), gt_poses)

    def results(self) -> dict[str, dict[str, Any]]:
        """``{reference name: {section: scores}}`` for the references that were scored."""
        refs: dict[str, dict[str, Any]] = {}
        if self.prior_depth.images:
            refs["layout prior"] = {"depth": self.prior_depth.compute()}
        if self.constant_depth.images:
            refs["constant depth"] = {"depth": self.constant_depth.compute()}
        if self.trivial_poses.pairs:
            refs["identity rotation, mean forward motion"] = {"ego_motion": self.trivial_poses.compute()}
        return refs
