"""Depth accuracy on data with ground truth: the error measures of Eigen et al., "Depth Map Prediction from a Single
Image using a Multi-Scale Deep Network" (NeurIPS 2014), evaluated as monodepth2 does (Godard et al., "Digging Into
Self-Supervised Monocular Depth Estimation", ICCV 2019, ``evaluate_depth.py``).

Per image: pixels with ground truth in ``(min_depth, max_depth)`` are kept; a monocular model knows depth only up to
scale, so the prediction is multiplied by ``median(gt) / median(pred)`` (median scaling); it is clamped to
``[min_depth, max_depth]``; the errors are computed over the kept pixels. The measures are averaged over images.

Two references tell whether a model learned more than the scene layout: the layout prior, the per-pixel median
depth of the training set (:func:`layout_prior`), and a constant map (:func:`constant_depth`), both median-scaled
like the model.
"""

from __future__ import annotations

import torch
from torch import Tensor

from filterkit.geometry.shapes import check_same, check_shape

#: The measures, in the order of monodepth2's table; ``delta_k`` is the fraction with ``max(p/g, g/p) < 1.25**k``.
DEPTH_MEASURES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "delta1", "delta2", "delta3")


def depth_errors(pred: Tensor, gt: Tensor) -> dict[str, Tensor]:
    """The depth measures of one set of pixels.

    Args:
        pred: ``(N,)`` predicted depth, positive, metres.
        gt: ``(N,)`` ground-truth depth, positive, metres.

    Returns:
        ``{measure: 0-d tensor}`` for every name of :data:`DEPTH_MEASURES`: ``abs_rel = mean |p - g| / g``,
        ``sq_rel = mean (p - g)^2 / g``, ``rmse = sqrt(mean (p - g)^2)``, ``rmse_log = sqrt(mean (log p - log g)^2)``,
        ``delta_k = mean [max(p / g, g / p) < 1.25^k]``.

    Example:
        >>> e = depth_errors(torch.tensor([2.0, 4.0]), torch.tensor([2.0, 2.0]))
        >>> e["abs_rel"].item(), e["rmse"].item(), e["delta1"].item()
        (0.5, 1.4142135381698608, 0.5)
    """
    ratio = torch.maximum(pred / gt, gt / pred)
    errors = {
        "abs_rel": ((pred - gt).abs() / gt).mean(),
        "sq_rel": ((pred - gt).square() / gt).mean(),
        "rmse": (pred - gt).square().mean().sqrt(),
        "rmse_log": (pred.log() - gt.log()).square().mean().sqrt(),
    }
    for k in (1, 2, 3):
        errors[f"delta{k}"] = (ratio < 1.25**k).float().mean()
    return errors


def median(values: Tensor, dim: int | None = None) -> Tensor:
    """The median as numpy computes it, the mean of the two middle values for an even count, NaN ignored.

    ``torch.median`` returns the lower of the two; monodepth2's median scaling is ``np.median``.

    Example:
        >>> median(torch.tensor([1.0, 2.0, 4.0, 8.0])).item()
        3.0
    """
    if dim is None:
        return median(values.reshape(-1), 0)
    ordered = values.sort(dim=dim).values  # NaN last
    count = (~values.isnan()).sum(dim=dim, keepdim=True)
    lower = ordered.gather(dim, ((count - 1) // 2).clamp(min=0))
    upper = ordered.gather(dim, (count // 2).clamp(max=values.shape[dim] - 1))
    middle = (lower + upper) / 2
    return torch.where(count > 0, middle, torch.full_like(middle, float("nan"))).squeeze(dim)


def layout_prior(depths: Tensor, valid: Tensor | None = None) -> Tensor:
    """The per-pixel median of training depth maps: the depth a model predicts if it learns only the layout.

    Args:
        depths: ``(N, 1, H, W)`` ground-truth depth of training frames, metres.
        valid: optional ``(N, 1, H, W)`` bool, False where a depth is missing.

    Returns:
        ``(1, H, W)`` per-pixel :func:`median` over the valid values; pixels with no valid value get the median of
        all valid values.

    Raises:
        ValueError: ``depths`` has the wrong shape or no valid value at all.
    """
    check_shape("depths", depths, "N 1 H W")
    keep = depths > 0 if valid is None else valid.bool() & (depths > 0)
    if not keep.any():
        raise ValueError("layout_prior: depths has no valid (positive) value")
    masked = torch.where(keep, depths, torch.full_like(depths, float("nan")))
    prior = median(masked, dim=0)
    return torch.where(prior.isnan(), median(depths[keep]), prior)


def constant_depth(gt: Tensor) -> Tensor:
    """The constant-map reference: ones shaped like ``gt``; median scaling turns it into each image's median depth."""
    return torch.ones_like(gt)


class DepthMetrics:
    """Depth measures averaged over images, with median scaling for monocular predictions.

    Args:
        min_depth: ground truth at or below this is not evaluated, predictions are clamped to at least this.
        max_depth: ground truth at or above this is not evaluated, predictions are clamped to at most this.
        median_scaling: scale each prediction by ``median(gt) / median(pred)`` over its evaluated pixels.

    Example:
        >>> meter = DepthMetrics(max_depth=80.0)
        >>> gt = torch.tensor([2.0, 4.0, 8.0]).view(1, 1, 1, 3)
        >>> meter.update(gt / 2, gt)  # right up to scale
        >>> meter.compute()["abs_rel"]
        0.0
    """

    def __init__(self, min_depth: float = 1e-3, max_depth: float = 80.0, median_scaling: bool = True):
        if not 0 < min_depth < max_depth:
            raise ValueError(f"expected 0 < min_depth < max_depth, got min_depth={min_depth}, max_depth={max_depth}")
        self.min_depth, self.max_depth, self.median_scaling = min_depth, max_depth, median_scaling
        self.reset()

    def reset(self) -> None:
        """Forgets every image seen so far."""
        self.sums = dict.fromkeys(DEPTH_MEASURES, 0.0)
        self.ratios: list[float] = []
        self.images = 0

    @torch.no_grad()
    def update(self, pred: Tensor, gt: Tensor, valid: Tensor | None = None) -> None:
        """Adds a batch of depth maps.

        Args:
            pred: ``(B, 1, H, W)`` predicted depth, metres (resize it to the ground truth's size first).
            gt: ``(B, 1, H, W)`` ground-truth depth, metres; non-positive values are missing.
            valid: optional ``(B, 1, H, W)`` bool, False for pixels not to evaluate.

        Raises:
            ValueError: shapes do not fit.
        """
        shape = check_shape("pred", pred, "B 1 H W")
        check_same("pred and gt shape", pred=shape, gt=check_shape("gt", gt, "B 1 H W"))
        keep = (gt > self.min_depth) & (gt < self.max_depth)
        if valid is not None:
            check_same("valid and gt shape", valid=check_shape("valid", valid, "B 1 H W"), gt=shape)
            keep &= valid.bool()
        for p, g, k in zip(pred.double(), gt.double(), keep):
            if not k.any():
                continue
            p, g = p[k], g[k]
            if self.median_scaling:
                ratio = median(g) / median(p).clamp(min=1e-12)
                self.ratios.append(float(ratio))
                p = p * ratio
            errors = depth_errors(p.clamp(self.min_depth, self.max_depth), g)
            for name in DEPTH_MEASURES:
                self.sums[name] += float(errors[name])
            self.images += 1

    def compute(self) -> dict[str, float | int]:
        """The measures so far.

        Returns:
            ``{measure: mean over images}`` for :data:`DEPTH_MEASURES` (NaN before any image), ``"images"``, and
            with median scaling ``"scale_median"`` / ``"scale_std"``, the median of the per-image scale factors and
            their standard deviation relative to it (monodepth2's ``std(ratios / median)``: a small spread means the
            model's scale is consistent, comparable between models of other scales).
        """
        n = self.images
        result: dict[str, float | int] = {k: (v / n if n else float("nan")) for k, v in self.sums.items()}
        result["images"] = n
        if self.median_scaling:
            ratios = torch.tensor(self.ratios, dtype=torch.float64)
            scale = median(ratios) if n else torch.tensor(float("nan"))
            result["scale_median"] = float(scale)
            result["scale_std"] = float((ratios / scale).std(correction=0)) if n else float("nan")
        return result
