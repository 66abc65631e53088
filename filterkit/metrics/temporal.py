"""Temporal consistency (TC) of video segmentation: the mIoU of each prediction against its predecessor warped by
optical flow (paper, appendix "Evaluation Metrics"; Liu et al., "Efficient Semantic Video Segmentation with
Per-frame Inference", ECCV 2020).

For each pair of neighbouring frames the prediction of ``t - 1`` is warped into frame ``t`` with the flow from ``t``
to ``t - 1``, sampling the nearest label (class ids are never blended), and intersection and union of the warped
against the actual prediction of ``t`` are accumulated over all pairs of the split; TC is the mean class IoU.
Pixels whose warp source lies outside the image are not counted. Optionally, pixels occluded between the frames
are not counted either (forward-backward flow consistency, off by default as in the published protocol).

``etc_compatible=True`` reproduces the public ETC script (``tool/eval_tc.py`` of Liu et al.'s code) instead:
the prediction of ``t`` is warped into ``t - 1`` with the flow from ``t - 1`` to ``t``, bilinearly blending the
class ids with border replication (FlowNet2's ``Resample2d``) and truncating to an integer, and the mean runs over
all classes, absent classes scoring 0. ``docs/metrics.md`` compares the two.
"""

from __future__ import annotations

import torch
from torch import Tensor

from filterkit.geometry import backward_warp
from filterkit.geometry.shapes import check_same, check_shape
from filterkit.metrics.miou import class_iou, confusion_matrix, nan_to_none

#: Forward-backward consistency thresholds (Sundaram et al., "Dense Point Trajectories by GPU-Accelerated Large
#: Displacement Optical Flow", ECCV 2010, with the constants of Meister et al., "UnFlow", AAAI 2018).
OCCLUSION_ALPHA1, OCCLUSION_ALPHA2 = 0.01, 0.5


def occlusion_mask(flow_cur_to_prev: Tensor, flow_prev_to_cur: Tensor) -> Tensor:
    """Pixels of frame ``t`` that are visible in frame ``t - 1`` by forward-backward flow consistency.

    A pixel ``p`` is kept when the flow back from where it went returns it home:
    ``|f(p) + b(p + f(p))|^2 <= a1 (|f(p)|^2 + |b(p + f(p))|^2) + a2`` with ``f`` = ``flow_cur_to_prev`` and ``b`` =
    ``flow_prev_to_cur`` sampled bilinearly (``a1 = 0.01``, ``a2 = 0.5``, Sundaram et al. 2010 / Meister et al. 2018).

    Args:
        flow_cur_to_prev: ``(B, 2, H, W)`` flow at the pixels of ``t`` pointing into ``t - 1``.
        flow_prev_to_cur: ``(B, 2, H, W)`` flow at the pixels of ``t - 1`` pointing into ``t``.

    Returns:
        ``(B, H, W)`` bool, True where the pixel is not occluded (and its source is inside the image).
    """
    back, inside = backward_warp(flow_prev_to_cur, flow_cur_to_prev)
    mismatch = (flow_cur_to_prev + back).square().sum(1)
    magnitude = flow_cur_to_prev.square().sum(1) + back.square().sum(1)
    return (mismatch <= OCCLUSION_ALPHA1 * magnitude + OCCLUSION_ALPHA2) & inside[:, 0].bool()


def resample2d_labels(labels: Tensor, flow: Tensor) -> Tensor:
    """Bilinear warp of class ids as FlowNet2's ``Resample2d`` does it, truncated to integers like ``astype(uint8)``.

    ``out(p) = sum_q w_q labels(q)`` over the four neighbours of ``p + flow(p)``, neighbour indices clamped to the
    image (border replication), each weighted term formed in float64 and rounded to float32 and the sum
    accumulated in float32, as in the CUDA kernel; then truncated toward zero. Only the ETC-compatible TC uses it.

    Args:
        labels: ``(B, H, W)`` integer class ids in ``[0, 255]``.
        flow: ``(B, 2, H, W)`` displacement from each output pixel to its source position, pixels.

    Returns:
        ``(B, H, W)`` int64 blended and truncated ids.
    """
    B, H, W = labels.shape
    grid_v, grid_u = torch.meshgrid(torch.arange(H, device=flow.device), torch.arange(W, device=flow.device),
                                    indexing="ij")
    xf = grid_u.to(torch.float32) + flow[:, 0].float()
    yf = grid_v.to(torch.float32) + flow[:, 1].float()
    alpha, beta = (xf - xf.floor()).double(), (yf - yf.floor()).double()
    x0, y0 = xf.floor().long(), yf.floor().long()
    xl, xr = x0.clamp(0, W - 1), (x0 + 1).clamp(0, W - 1)
    yt, yb = y0.clamp(0, H - 1), (y0 + 1).clamp(0, H - 1)
    flat = labels.reshape(B, H * W).double()

    def at(y: Tensor, x: Tensor) -> Tensor:
        return flat.gather(1, (y * W + x).reshape(B, H * W)).view(B, H, W)

    val = torch.zeros(B, H, W, dtype=torch.float32, device=flow.device)
    for weight, y, x in (((1 - alpha) * (1 - beta), yt, xl), (alpha * (1 - beta), yt, xr),
                         ((1 - alpha) * beta, yb, xl), (alpha * beta, yb, xr)):
        val = val + (weight * at(y, x)).float()
    return val.to(torch.uint8).long()


class TemporalConsistency:
    """TC of the predictions of a split: mean class IoU of each prediction against its flow-warped predecessor.

    Args:
        num_classes: number of classes ``K``.
        ignore_index: label value never counted (e.g. in warped ground truth).
        occlusion_mask: also drop pixels occluded between the two frames (forward-backward check; needs
            ``flow_prev_to_cur``). Off by default, as in the published protocol.
        etc_compatible: reproduce the public ETC script (see the module docstring; needs ``flow_prev_to_cur``).

    Example:
        >>> meter = TemporalConsistency(num_classes=2)
        >>> prev = torch.tensor([[[0, 0, 1, 1]]])
        >>> flow = torch.zeros(1, 2, 1, 4)
        >>> flow[:, 0] = -1.0  # the scene moved one pixel right between t - 1 and t
        >>> meter.update(prev, torch.tensor([[[0, 0, 0, 1]]]), flow)
        >>> meter.compute()["tc"]  # pixel 0 has no source; class 0: 2/2, class 1: 1/1
        1.0
    """

    def __init__(self, num_classes: int = 19, ignore_index: int = 255, *, occlusion_mask: bool = False,
                 etc_compatible: bool = False):
        if num_classes < 1:
            raise ValueError(f"num_classes must be positive, got {num_classes}")
        if etc_compatible and occlusion_mask:
            raise ValueError("etc_compatible reproduces the ETC script, which has no occlusion mask: "
                             "set at most one of etc_compatible and occlusion_mask")
        self.num_classes, self.ignore_index = num_classes, ignore_index
        self.occlusion_mask, self.etc_compatible = occlusion_mask, etc_compatible
        self.reset()

    @property
    def needs_flow_prev_to_cur(self) -> bool:
        """Whether :meth:`update` needs the flow from ``t - 1`` to ``t`` as well."""
        return self.occlusion_mask or self.etc_compatible

    def reset(self) -> None:
        """Forgets every pair seen so far."""
        self.confusion = torch.zeros(self.num_classes, self.num_classes, dtype=torch.int64)
        self.pairs = 0

    @torch.no_grad()
    def update(self, pred_prev: Tensor, pred_cur: Tensor, flow_cur_to_prev: Tensor | None = None,
               flow_prev_to_cur: Tensor | None = None) -> None:
        """Adds a batch of neighbouring prediction pairs.

        Args:
            pred_prev: ``(B, H, W)`` integer prediction of frame ``t - 1``.
            pred_cur: ``(B, H, W)`` integer prediction of frame ``t``.
            flow_cur_to_prev: ``(B, 2, H, W)`` displacement from each pixel of frame ``t`` to where it was in frame
                ``t - 1``, so that ``backward_warp(pred_prev, flow_cur_to_prev, mode="nearest")`` is the warped
                prediction (a flow teacher's ``teacher(source=frame_prev, target=frame_cur)``). Not used with
                ``etc_compatible``.
            flow_prev_to_cur: ``(B, 2, H, W)`` displacement from each pixel of ``t - 1`` to where it is in ``t``
                (``teacher(source=frame_cur, target=frame_prev)``); needed with ``occlusion_mask`` or
                ``etc_compatible``.

        Raises:
            ValueError: a tensor has the wrong shape or a flow the configuration needs is missing.
        """
        b, h, w = check_shape("pred_prev", pred_prev, "B H W")
        check_same("pred_prev and pred_cur shape", pred_prev=(b, h, w),
                   pred_cur=check_shape("pred_cur", pred_cur, "B H W"))
        for name, flow in (("flow_cur_to_prev", flow_cur_to_prev), ("flow_prev_to_cur", flow_prev_to_cur)):
            if flow is not None:
                check_same(f"{name} and predictions shape", **{name: check_shape(name, flow, "B 2 H W")},
                           pred_cur=(b, 2, h, w))
        if self.needs_flow_prev_to_cur and flow_prev_to_cur is None:
            option = "etc_compatible" if self.etc_compatible else "occlusion_mask"
            raise ValueError(f"TemporalConsistency({option}=True).update needs flow_prev_to_cur (B, 2, H, W)")
        if self.etc_compatible:
            warped = resample2d_labels(pred_cur, flow_prev_to_cur)
            self.confusion += confusion_matrix(pred_prev, warped, self.num_classes, self.ignore_index)
        else:
            if flow_cur_to_prev is None:
                raise ValueError("TemporalConsistency.update needs flow_cur_to_prev (B, 2, H, W)")
            warped, inside = backward_warp(pred_prev, flow_cur_to_prev.float(), mode="nearest")
            valid = inside[:, 0].bool()
            if self.occlusion_mask:
                valid &= occlusion_mask(flow_cur_to_prev.float(), flow_prev_to_cur.float())
            self.confusion += confusion_matrix(pred_cur, warped, self.num_classes, self.ignore_index, valid)
        self.pairs += b

    def compute(self) -> dict[str, float | int | list[float | None]]:
        """The scores so far.

        Returns:
            ``{"tc": mean class IoU, "tc_per_class": per-class IoU (None for absent classes), "pairs": number of
            frame pairs}``. The mean runs over classes present in either map; with ``etc_compatible`` over all
            ``K`` classes, absent ones counting 0, as the ETC script does. ``tc`` is NaN before any pixel.
        """
        iou = class_iou(self.confusion)
        present = ~iou.isnan()
        if self.etc_compatible:
            tc = float(iou.nan_to_num(0.0).mean()) if present.any() else float("nan")
        else:
            tc = float(iou[present].mean()) if present.any() else float("nan")
        return {"tc": tc, "tc_per_class": nan_to_none(iou), "pairs": self.pairs}
