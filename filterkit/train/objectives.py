"""The loss terms of the training stages (``LOSS_TERMS`` of the recipe schema), from the filter's outputs and the
functions of :mod:`filterkit.losses` (paper, sections "Learning of Geometry & Motion" and "Model Training").

Each term is a function of a :class:`~filterkit.train.rollout.Rollout`; a stage's objective is the weighted sum of
the terms its recipe lists. :class:`StageObjective` is the ``nn.Module`` whose ``forward`` computes them, so that
``DistributedDataParallel`` can wrap it.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from filterkit.data.labels import check_class_ids
from filterkit.data.sample import Clip
from filterkit.losses import (
    edge_aware_smoothness,
    flow_distillation_loss,
    min_reprojection_loss,
    segmentation_loss,
    temporal_consistency_loss,
)
from filterkit.recipe.schema import StageSpec
from filterkit.train.rollout import Rollout, full_precision, is_causal
from filterkit.train.stages import VIEW_SYNTHESIS_TERMS, active_terms


def _labelled_ce(logits: Tensor, labels: Tensor, labelled: Tensor) -> Tensor:
    """Cross entropy over the labelled maps of ``logits`` ``(N, K, H, W)``, labels ``(N, H, W)``, ``labelled``
    ``(N,)``; a batch without labels gives a zero that keeps the graph (every rank of DDP backpropagates alike)."""
    if not bool(labelled.any()):
        return logits.sum() * 0.0
    with full_precision(logits):
        return segmentation_loss(logits[labelled].float(), labels[labelled])


def segmentation(r: Rollout) -> Tensor:
    """``L_Segm``: cross entropy on the labelled frames.

    Per frame (stage 1): the anchor's own segmentation. Unrolled (stage 4, eq. 10): the filter's output ``y_t`` of
    every labelled frame of the clip (:meth:`Rollout.segmentation`).
    """
    logits, labels, labelled = r.segmentation()
    try:
        return _labelled_ce(logits, labels, labelled)
    except ValueError:  # the loss checks the labels itself; only then are they read again, to name the clips
        check_class_ids(labels[labelled], logits.shape[1], r.clip.sequence)
        raise


def photometric(r: Rollout, match_gain: bool = False) -> Tensor:
    """``L_Photo`` of the view synthesis (eq. 2-3): per-pixel minimum over the sources of the reprojection error of
    the anchor rendered from each (``x^_t = F_fwd(x_s, D_s, T_{s -> t}, K)``, or the ``backward`` inverse warp), with
    monodepth2's auto-masking; each source gain-matched to the anchor with ``match_gain``. With several synthesis
    strides, the mean over them of the loss of each one's depth upsampled to the image (monodepth2's scales)."""
    sources = [r.clip.images[:, s] for s in r.sources]
    terms = []
    for stride in r.synthesis_strides:
        warped, valid = zip(*(r.synthesised_anchor(s, stride) for s in r.sources))
        with full_precision(warped[0]):
            terms.append(min_reprojection_loss(list(warped), list(valid), sources, r.clip.images[:, r.anchor],
                                               match_gain=match_gain))
    return torch.stack(terms).mean()


def smoothness(r: Rollout) -> Tensor:
    """``L_Reg`` (eq. 4): edge-aware smoothness of the mean-normalised disparity ``1 / D`` that the view synthesis
    warps with (each source's, averaged; the anchor's with the ``backward`` view synthesis). With several synthesis
    strides, monodepth2's mean over them of each stride's term against the image area-downsampled to it, divided by
    the stride.

    The disparity is the inverse depth, as Godard et al. smooth it, not the decoder's sigmoid ``sigma``: under the
    paper's ``1/D = 1/D_min + (1/D_max - 1/D_min) sigma`` the sigmoid grows with depth, and its mean-normalised
    gradients are about 1/175 of the inverse depth's on the synthetic scenes and halve when the depth doubles, so
    that the term would push the scale outwards instead of being blind to it."""
    terms = []
    for s in r.synthesis_depth_frames:
        for stride in r.synthesis_strides:
            depth = r.frame_depth(s).depth[stride]
            with full_precision(depth):
                image = F.avg_pool2d(r.clip.images[:, s].float(), stride)
                terms.append(edge_aware_smoothness(1.0 / depth.float(), image) / stride)
    return torch.stack(terms).mean()


def residual_flow(r: Rollout, moving_threshold: float | None = None) -> Tensor:
    """``L_Flow`` (eq. 5): L1 between the residual flow ``Delta_t`` decoded from ``(s_ego, h_t)``, upsampled to the
    image, and the teacher's flow from the ego-warped image ``x^_t`` to ``x_t``, on the pixels the warp covers
    (motion-balanced with ``moving_threshold``, :func:`~filterkit.losses.flow_distillation_loss`); averaged over the
    steps of the clip. A filter without ego-motion compensation (flow-only) learns the whole flow from ``x_{t-1}``
    to ``x_t``."""
    terms = []
    for t in range(1, r.T):
        valid = r.flow_source_image(t, "residual_flow")[1]
        target = r.teacher_flow(t, "residual_flow")
        with full_precision(target):
            terms.append(flow_distillation_loss(r.residual_flow(t, "residual_flow"), target, valid=valid,
                                                moving_threshold=moving_threshold))
    return torch.stack(terms).mean()


def ego_photometric(r: Rollout, match_gain: bool = False) -> Tensor:
    """``L_Ego`` (eq. 9): ``1/T sum_t L_Photo(x^_t, x_t)`` of the ego-warped images of the unrolled filter, whose
    poses come from the recurrent camera state; with the auto-masking of stage 1 against the unwarped ``x_{t-1}``
    (and its gain matching with ``match_gain``)."""
    images, terms = r.clip.images, []
    for t in range(1, r.T):
        warped, valid = r.ego_warped_image(t, "ego_photometric")
        with full_precision(warped):
            terms.append(min_reprojection_loss([warped], [valid], [images[:, t - 1]], images[:, t],
                                               match_gain=match_gain))
    return torch.stack(terms).mean()


def temporal_consistency(r: Rollout) -> Tensor:
    """``L_TC`` (eq. 10): consistency of the segmentation ``y~_t`` decoded from the propagated state with the
    prediction ``y_t``, weighted by where the propagated state holds a moved point of ``s_{t-1}``
    (``StepOutputs.propagated_valid``; every pixel alike for a predict step that cannot say), averaged over the steps
    of the clip."""
    terms = []
    for t in range(1, r.T):
        out = r.outputs[t]
        propagated = r.require(out.logits_propagated, "the propagated segmentation (StepOutputs.logits_propagated)",
                               "temporal_consistency")
        valid = out.propagated_valid
        if valid is not None:
            valid = F.interpolate(valid.float(), size=r.size, mode="nearest")
        with full_precision(propagated):
            terms.append(temporal_consistency_loss(propagated.float(), out.logits.float(), valid=valid))
    return torch.stack(terms).mean()


#: Loss term name (``LOSS_TERMS``) -> its function of a rollout.
TERMS: dict[str, Callable[[Rollout], Tensor]] = {
    "segmentation": segmentation,
    "photometric": photometric,
    "smoothness": smoothness,
    "residual_flow": residual_flow,
    "ego_photometric": ego_photometric,
    "temporal_consistency": temporal_consistency,
}


class StageObjective(nn.Module):
    """The loss terms of one stage as a module: ``forward(clip) -> {term: unweighted scalar}``.

    The flow teacher is held outside the module tree: it is not checkpointed, and DDP does not broadcast it.

    Args:
        model: the filter.
        spec: the stage (its ``frames`` and ``losses``; terms of weight 0 are not computed).
        teacher: the stage's flow teacher, or None.
        loc: the stage's place in the recipe, e.g. ``stages.1``.
    """

    def __init__(self, model: nn.Module, spec: StageSpec, teacher: nn.Module | None = None, loc: str = "stages"):
        super().__init__()
        self.model = model
        self.frames, self.terms, self.loc = list(spec.frames), tuple(active_terms(spec)), loc
        self.view_synthesis = spec.view_synthesis
        # a stage that synthesises views segments its anchor per frame, as stage 1 does, on any frames
        self.unrolled_segmentation = is_causal(self.frames) and not set(VIEW_SYNTHESIS_TERMS) & set(self.terms)
        self.synthesis_strides = tuple(spec.photometric_loss.strides)
        self._teacher = (teacher,)
        self._terms = {term: TERMS[term] for term in self.terms}
        if "residual_flow" in self._terms:
            self._terms["residual_flow"] = partial(residual_flow, moving_threshold=spec.flow_loss.moving_threshold)
        for term in ("photometric", "ego_photometric"):
            if term in self._terms:
                self._terms[term] = partial(TERMS[term], match_gain=spec.photometric_loss.match_gain)

    def rollout(self, clip: Clip, losses: bool = True) -> Rollout:
        """A rollout of the model over ``clip`` with this stage's frames and teacher; ``losses=False`` leaves out
        what only the loss terms read (the propagated segmentation of ``L_TC``), for the validation."""
        return Rollout(self.model, clip, self.frames, self._teacher[0], self.loc,
                       decode_segmentation=bool({"segmentation", "temporal_consistency"} & set(self.terms)),
                       decode_propagated=losses and "temporal_consistency" in self.terms,
                       view_synthesis=self.view_synthesis,
                       synthesis_strides=self.synthesis_strides, unrolled_segmentation=self.unrolled_segmentation)

    def forward(self, clip: Clip) -> dict[str, Tensor]:
        r = self.rollout(clip)
        return {term: loss(r) for term, loss in self._terms.items()}
