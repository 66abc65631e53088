"""A few validation numbers at the end of a stage, on held-out clips with ground truth.

What is measured follows the stage's loss terms: the view synthesis (``photometric``) -> depth abs-rel and
``delta < 1.25`` with median scaling; ``residual_flow`` -> end-point error of the residual flow against the teacher,
and that of predicting zero; ``ego_photometric`` -> photometric error of the ego-warped images against that of the
unwarped previous frame, and the relative pose error when the clips have poses; ``segmentation`` -> mIoU. The meters
are those of :mod:`filterkit.metrics`. Full evaluation is ``filterkit eval``; these numbers say whether a stage
learned what it was for.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset, Subset

from filterkit.data.sample import Clip, collate_clips
from filterkit.eval.flows import GROUND_TRUTH, has_flow_ground_truth, moving_pixels
from filterkit.filter.contracts import teacher_flow
from filterkit.losses import photometric_error
from filterkit.metrics.depth import DepthMetrics
from filterkit.metrics.miou import MeanIoU
from filterkit.metrics.motion import FlowEPE, RelativePoseError, relative_poses
from filterkit.registry import build
from filterkit.train.data import evenly_spaced
from filterkit.train.objectives import StageObjective
from filterkit.train.rollout import FULL_RES, Rollout

#: Validation batches (of the stage's batch size) at the end of a stage.
VALIDATION_BATCHES = 4


class _Mean:
    def __init__(self) -> None:
        self.total, self.count = 0.0, 0

    def add(self, values: torch.Tensor, mask: torch.Tensor) -> None:
        self.total += float((values * mask).sum())
        self.count += int(mask.sum())

    def value(self) -> float:
        return self.total / self.count if self.count else float("nan")


def _depth(r: Rollout, meter: DepthMetrics) -> None:
    if r.clip.depth is not None:
        meter.update(r.frame_depth(r.anchor).depth[FULL_RES].float(), r.clip.depth[:, r.anchor])


def _residual_flow(r: Rollout, ours: FlowEPE, zero: FlowEPE, true_flow: nn.Module | None) -> None:
    true_flow = true_flow if has_flow_ground_truth(r.clip) else None
    for t in range(1, r.T):
        valid = r.flow_source_image(t, "residual_flow")[1].bool()
        teacher = r.teacher_flow(t, "residual_flow")
        moving = torch.zeros_like(valid)
        if true_flow is not None:
            images = r.clip.images
            full = teacher_flow(true_flow, images[:, t - 1], images[:, t], r.clip, (t - 1, t))
            moving = moving_pixels(r.clip, t, full)
        ours.update(r.residual_flow(t, "residual_flow"), teacher, moving, valid)
        zero.update(torch.zeros_like(teacher), teacher, moving, valid)


def _ego(r: Rollout, warped_error: _Mean, identity_error: _Mean, poses: RelativePoseError) -> None:
    images = r.clip.images
    for t in range(1, r.T):
        warped, valid = r.ego_warped_image(t, "ego_photometric")
        warped_error.add(photometric_error(warped, images[:, t]), valid)
        identity_error.add(photometric_error(images[:, t - 1], images[:, t]), valid)
    if r.clip.poses is not None:
        pred = torch.stack([o.pose.float() for o in r.outputs[1:]], dim=1)
        poses.update(pred, relative_poses(r.clip.poses))


def _segmentation(r: Rollout, meter: MeanIoU) -> None:
    logits, labels, mask = r.segmentation()
    if mask.any():
        meter.update(logits[mask].argmax(1), labels[mask])


@torch.no_grad()
def validate(objective: StageObjective, batches: Iterable[Clip], device: torch.device) -> dict[str, float]:
    """Measures a stage's model on validation batches (the model in eval mode).

    Args:
        objective: the stage's objective (its model, frames, terms and teacher).
        batches: validation clips of the stage's frames.
        device: where the model is.

    Returns:
        ``{measure: value}``; a measure whose ground truth the data lacks is left out.
    """
    model: nn.Module = objective.model
    terms = set(objective.terms)
    depth = DepthMetrics(min_depth=model.min_depth, max_depth=model.max_depth)
    ours, zero, poses = FlowEPE(), FlowEPE(), RelativePoseError()
    warped_error, identity_error = _Mean(), _Mean()
    miou = MeanIoU(num_classes=model.num_classes)
    # the whole true flow carries the moving pixels to the frame they are scored at
    true_flow = build("flow_teachers", GROUND_TRUTH, {"kind": "flow"}).eval() if "residual_flow" in terms else None
    model.eval()
    for clip in batches:
        r = objective.rollout(clip.to(device), losses=False)
        if "photometric" in terms:
            _depth(r, depth)
        if "residual_flow" in terms:
            _residual_flow(r, ours, zero, true_flow)
        if "ego_photometric" in terms:
            _ego(r, warped_error, identity_error, poses)
        if "segmentation" in terms:
            _segmentation(r, miou)
    result: dict[str, float] = {}
    if depth.images:
        d = depth.compute()
        result.update(depth_abs_rel=d["abs_rel"], depth_delta1=d["delta1"])
    if ours.counts["moving"] + ours.counts["static"]:
        o, z = ours.compute(), zero.compute()
        result.update(residual_epe=o["epe"], zero_residual_epe=z["epe"])
        if ours.counts["moving"]:
            result.update(residual_epe_moving=o["epe_moving"], zero_residual_epe_moving=z["epe_moving"])
    if warped_error.count:
        result.update(ego_photometric_error=warped_error.value(), identity_photometric_error=identity_error.value())
    if poses.pairs:
        p = poses.compute()
        result.update(pose_t_err=p["t_err"], pose_r_err=p["r_err"])
    if "segmentation" in terms and int(miou.confusion.sum()):
        result["miou"] = miou.compute()["miou"]
    return result


def validate_stage(objective: StageObjective, dataset: Dataset, batch_size: int, device: torch.device,
                   batches: int = VALIDATION_BATCHES) -> dict[str, float]:
    """The numbers at the end of a stage: :func:`validate` on ``batches`` batches of clips spread evenly over the
    validation split (its clips come sequence by sequence, so the first batches would all be of one sequence).

    Args:
        objective: the stage's objective.
        dataset: the validation split with the stage's frames.
        batch_size: clips per batch (the stage's).
        device: where the model is.
        batches: how many batches.
    """
    clips = Subset(dataset, evenly_spaced(len(dataset), batches * batch_size))
    loader = DataLoader(clips, batch_size=batch_size, shuffle=False, collate_fn=collate_clips)
    return validate(objective, loader, device)
