"""Ego-motion and object-motion accuracy on data with ground truth.

Ego-motion: the relative pose error of each frame pair (Sturm et al., "A Benchmark for the Evaluation of RGB-D SLAM
Systems", IROS 2012): for a predicted ``T_{t-1 -> t}`` and the true one, the translation error
``|s t_pred - t_gt|`` (metres) and the rotation error, the angle of ``R_gt^T R_pred`` (degrees). A monocular model
knows translation only up to scale, so one scale ``s`` per clip aligns the predicted translations with the true ones
in the least-squares sense, ``s = max(0, sum t_gt . t_pred / sum |t_pred|^2)`` (the alignment of monodepth2's
``compute_ate``, applied to the pairs of a clip, not below 0: translations that point backwards are not turned round). The trivial reference (:func:`trivial_poses`) is the identity
rotation with a constant forward translation, which the scale alignment turns into the clip's mean forward motion.

Object motion: the end-point error of the residual flow, on the pixels of independently moving objects and on the
static scene apart (a zero residual flow is the trivial reference).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from filterkit.geometry import compose, invert_pose
from filterkit.geometry.shapes import check_same, check_shape


def relative_poses(cam_to_world: Tensor) -> Tensor:
    """The camera motions between neighbouring frames of a clip.

    Args:
        cam_to_world: ``(B, T, 4, 4)`` camera-to-world poses of ``T`` frames.

    Returns:
        ``(B, T - 1, 4, 4)`` poses ``T_{t-1 -> t} = P_t^-1 P_{t-1}`` mapping camera ``t - 1`` to camera ``t`` coordinates.
    """
    B, T, _, _ = check_shape("cam_to_world", cam_to_world, "B T 4 4")
    prev = cam_to_world[:, :-1].reshape(-1, 4, 4)
    world_to_cur = invert_pose(cam_to_world[:, 1:].reshape(-1, 4, 4))
    return compose(prev, world_to_cur).view(B, T - 1, 4, 4)


def rotation_angle_deg(R: Tensor) -> Tensor:
    """The rotation angle of rotation matrices ``(..., 3, 3)``, degrees in ``[0, 180]``.

    ``atan2(|R - R^T| / (2 sqrt 2), (tr R - 1) / 2)``: the sine and cosine of the angle, which stays accurate for the
    small angles of frame-to-frame errors where ``acos((tr R - 1) / 2)`` loses half its digits.
    """
    cos = (R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    sin = (R - R.transpose(-1, -2)).flatten(-2).norm(dim=-1) / (2 * math.sqrt(2))
    return torch.rad2deg(torch.atan2(sin, cos))


def pose_errors(pred: Tensor, gt: Tensor) -> tuple[Tensor, Tensor]:
    """Relative pose errors of the frame pairs of clips, with one translation scale per clip.

    Args:
        pred: ``(B, N, 4, 4)`` predicted ``T_{t-1 -> t}`` of the ``N`` pairs of ``B`` clips.
        gt: ``(B, N, 4, 4)`` true poses of the same pairs.

    Returns:
        ``t_err`` ``(B, N)`` metres after scale alignment and ``r_err`` ``(B, N)`` degrees. The scale is the
        least-squares one, but not below 0: a clip whose translations point backwards scores as a clip of no motion,
        where a negative scale would turn them round and score them as right.

    Example:
        >>> gt = torch.eye(4).repeat(1, 2, 1, 1)
        >>> gt[0, :, 2, 3] = torch.tensor([1.0, 3.0])  # forward 1 m then 3 m
        >>> pred = gt.clone()
        >>> pred[0, :, 2, 3] = 0.5  # right direction, wrong scale and no change of speed
        >>> pose_errors(pred, gt)[0].tolist()  # s = 4 scales both to 2 m, 1 m off each
        [[1.0, 1.0]]
    """
    check_same("pred and gt shape", pred=check_shape("pred", pred, "B N 4 4"), gt=check_shape("gt", gt, "B N 4 4"))
    t_pred, t_gt = pred[..., :3, 3].double(), gt[..., :3, 3].double()
    scale = (t_gt * t_pred).sum((1, 2)).clamp(min=0.0) / t_pred.square().sum((1, 2)).clamp(min=1e-12)
    t_err = (scale[:, None, None] * t_pred - t_gt).norm(dim=-1)
    r_err = rotation_angle_deg(gt[..., :3, :3].double().transpose(-1, -2) @ pred[..., :3, :3].double())
    return t_err, r_err


def translation_error_parts(pred: Tensor, gt: Tensor) -> dict[str, Tensor]:
    """Splits the translation error of :func:`pose_errors` into what the direction and the length of each
    predicted translation cost, and says how well the predicted speed follows the true one within each clip.

    * ``direction``: ``t_err`` of the predicted directions at the true lengths (only the directions wrong), with the
      same per-clip scale alignment (which then scales a right pair too where other pairs turn away);
    * ``speed``: ``t_err`` of the true direction at the predicted length (only the speed wrong), with the same
      per-clip scale alignment;
    * ``speed_corr``: the correlation over the pairs of a clip of the predicted and the true lengths (0 where
      either does not vary);
    * ``speed_spread``: the spread of the predicted lengths over a clip relative to their mean (coefficient of
      variation), to compare with that of the true lengths (``speed_spread`` of ``gt`` itself).

    Args:
        pred: ``(B, N, 4, 4)`` predicted ``T_{t-1 -> t}`` of the ``N >= 2`` pairs of ``B`` clips.
        gt: ``(B, N, 4, 4)`` true poses of the same pairs.

    Returns:
        ``{"direction": (B, N) metres, "speed": (B, N) metres, "speed_corr": (B,), "speed_spread": (B,)}``.

    Example:
        >>> gt = torch.eye(4).repeat(1, 2, 1, 1)
        >>> gt[0, :, 2, 3] = torch.tensor([1.0, 3.0])
        >>> pred = gt.clone()
        >>> pred[0, 1, :3, 3] = torch.tensor([3.0, 0.0, 0.0])  # the second pair sideways at the right speed
        >>> parts = translation_error_parts(pred, gt)
        >>> parts["speed"].tolist(), parts["speed_corr"].tolist()
        ([[0.0, 0.0]], [1.0])
    """
    check_same("pred and gt shape", pred=check_shape("pred", pred, "B N 4 4"), gt=check_shape("gt", gt, "B N 4 4"))
    if pred.shape[1] < 2:
        raise ValueError(f"pred: expected clips of at least 2 frame pairs to compare speeds, got {pred.shape[1]}")
    t_pred, t_gt = pred[..., :3, 3].double(), gt[..., :3, 3].double()
    len_pred, len_gt = t_pred.norm(dim=-1, keepdim=True), t_gt.norm(dim=-1, keepdim=True)
    true_lengths, true_directions = pred.double().clone(), pred.double().clone()
    true_lengths[..., :3, 3] = t_pred / len_pred.clamp(min=1e-12) * len_gt
    true_directions[..., :3, 3] = t_gt / len_gt.clamp(min=1e-12) * len_pred
    a, b = (x[..., 0] - x[..., 0].mean(1, keepdim=True) for x in (len_pred, len_gt))
    corr = (a * b).sum(1) / (a.square().sum(1) * b.square().sum(1)).sqrt().clamp(min=1e-24)
    spread = len_pred[..., 0].std(1) / len_pred[..., 0].mean(1).clamp(min=1e-12)
    return {"direction": pose_errors(true_lengths, gt)[0], "speed": pose_errors(true_directions, gt)[0],
            "speed_corr": corr, "speed_spread": spread}


def trivial_poses(gt: Tensor) -> Tensor:
    """The trivial ego-motion: identity rotation and a unit translation along the optical axis, ``(0, 0, +-1)``, for
    every pair, in the direction each clip travels (a camera driving forward moves the scene back: its
    ``T_{t-1 -> t}`` has ``t_z < 0``).

    With the per-clip scale alignment of :func:`pose_errors` the translation becomes the clip's mean forward motion
    (``s = |mean t_z|``), so this scores both trivial references at once: identity rotation for ``r_err`` and constant
    mean forward translation for ``t_err``.

    Args:
        gt: ``(B, N, 4, 4)`` true poses of the pairs of ``B`` clips (their shape, dtype, device and direction).

    Returns:
        ``(B, N, 4, 4)`` poses.
    """
    poses = torch.eye(4, dtype=gt.dtype, device=gt.device).expand(gt.shape).clone()
    backwards = gt[..., 2, 3].sum(1, keepdim=True) < 0
    poses[..., 2, 3] = torch.where(backwards, -1.0, 1.0).to(gt.dtype).expand(gt.shape[:2])
    return poses


class RelativePoseError:
    """Mean relative pose error over the frame pairs of many clips (translation scale-aligned per clip).

    Example:
        >>> meter = RelativePoseError()
        >>> gt = torch.eye(4).repeat(1, 3, 1, 1)
        >>> gt[0, :, 2, 3] = 2.0
        >>> meter.update(trivial_poses(gt), gt)
        >>> meter.compute()
        {'t_err': 0.0, 'r_err': 0.0, 'pairs': 3}
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forgets every pair seen so far."""
        self.t_sum = self.r_sum = 0.0
        self.pairs = 0

    @torch.no_grad()
    def update(self, pred: Tensor, gt: Tensor) -> None:
        """Adds clips: ``pred`` and ``gt`` ``(B, N, 4, 4)`` poses ``T_{t-1 -> t}`` of the ``N`` pairs of each clip."""
        t_err, r_err = pose_errors(pred, gt)
        self.t_sum += float(t_err.sum())
        self.r_sum += float(r_err.sum())
        self.pairs += t_err.numel()

    def compute(self) -> dict[str, float | int]:
        """``{"t_err": metres, "r_err": degrees, "pairs": count}``, the means over pairs (NaN before any pair)."""
        n = self.pairs
        return {"t_err": self.t_sum / n if n else math.nan, "r_err": self.r_sum / n if n else math.nan, "pairs": n}


class FlowEPE:
    """Mean end-point error of a flow field on moving and on static pixels (e.g. the residual flow).

    Example:
        >>> meter = FlowEPE()
        >>> gt = torch.zeros(1, 2, 1, 2)
        >>> gt[0, 0, 0, 1] = 3.0  # pixel 1 moves 3 px right
        >>> meter.update(torch.zeros_like(gt), gt, moving=torch.tensor([[[[False, True]]]]))
        >>> meter.compute()
        {'epe_moving': 3.0, 'epe_static': 0.0, 'epe': 1.5, 'moving_pixels': 1, 'static_pixels': 1}
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forgets every pixel seen so far."""
        self.sums = {"moving": 0.0, "static": 0.0}
        self.counts = {"moving": 0, "static": 0}

    @torch.no_grad()
    def update(self, pred: Tensor, gt: Tensor, moving: Tensor, valid: Tensor | None = None) -> None:
        """Adds a batch of flow fields.

        Args:
            pred: ``(B, 2, H, W)`` predicted flow, pixels.
            gt: ``(B, 2, H, W)`` true flow on the same grid and in the same convention, pixels.
            moving: ``(B, 1, H, W)`` bool, True on independently moving pixels.
            valid: optional ``(B, 1, H, W)`` bool, False for pixels without ground truth.
        """
        shape = check_shape("pred", pred, "B 2 H W")
        check_same("pred and gt shape", pred=shape, gt=check_shape("gt", gt, "B 2 H W"))
        b, _, h, w = shape
        check_same("moving and flow size", moving=check_shape("moving", moving, "B 1 H W"), flow=(b, 1, h, w))
        epe = (pred.double() - gt.double()).norm(dim=1, keepdim=True)
        if valid is not None:
            check_same("valid and flow size", valid=check_shape("valid", valid, "B 1 H W"), flow=(b, 1, h, w))
        keep = torch.ones_like(moving, dtype=torch.bool) if valid is None else valid.bool()
        for name, mask in (("moving", keep & moving.bool()), ("static", keep & ~moving.bool())):
            self.sums[name] += float(epe[mask].sum())
            self.counts[name] += int(mask.sum())

    def compute(self) -> dict[str, float | int]:
        """``{"epe_moving", "epe_static", "epe"}`` in pixels (NaN where no pixel) and the pixel counts."""
        m, s = self.counts["moving"], self.counts["static"]
        return {
            "epe_moving": self.sums["moving"] / m if m else math.nan,
            "epe_static": self.sums["static"] / s if s else math.nan,
            "epe": (self.sums["moving"] + self.sums["static"]) / (m + s) if m + s else math.nan,
            "moving_pixels": m,
            "static_pixels": s,
        }
