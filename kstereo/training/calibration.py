"""Calibration of ``p_out`` after training: a Platt map fitted on validation data.

The mixture NLL trains ``p_out`` as the weight of a wide Gaussian, not as the probability
that the refined disparity is off by more than a pixel: measured on every render profile,
pixels with ``p_out`` near 0.45 were outliers (``|error| > 1 px``) 90-96% of the time. A
monotone map ``sigmoid(scale * logit(p_out) + shift)`` fitted by logistic regression on the
validation split (never a test split) makes ``p_out <= 0.05`` mean "at most a 5% chance of
an outlier" without touching the weights: the map is a setting of the outlier head
(``BayesianRefiner(p_out_calibration=...)``).
"""

from __future__ import annotations

from collections.abc import Iterable

import torch

from kstereo.models import BayesianRefiner, FusedRefiner

__all__ = ["fit_logistic", "fit_p_out_calibration", "outlier_evidence"]


def outlier_evidence(
    refiner: BayesianRefiner, record: dict, max_disparity: int, outlier_px: float = 1.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(logit, outlier)`` of one matched record's evaluable pixels, the logit before the
    refiner's own calibration.

    Evaluable: finite ground truth, not occluded (where the record knows), the whole search
    range inside the frame (``x >= max_disparity``).
    """
    cues = record.get("cues") if refiner.cue_channels else None
    inputs = [record[k][None].float() for k in ("d_raw", "cost_volume", "support")]
    out = FusedRefiner(refiner)(*inputs, None if cues is None else cues[None].float())
    gt = record["disparity"][None]
    columns = torch.arange(gt.shape[-1]).view(1, 1, 1, -1)
    evaluable = torch.isfinite(gt) & (columns >= max_disparity)
    if "occlusion" in record:
        evaluable &= ~record["occlusion"][None].bool()
    p = out.p_out[evaluable].double().clamp(1e-7, 1 - 1e-7)
    scale, shift = refiner.head.calibration
    logit = ((p / (1 - p)).log() - shift) / scale
    return logit, (out.disparity - gt).abs()[evaluable] > outlier_px


def fit_logistic(z: torch.Tensor, y: torch.Tensor, steps: int = 50) -> tuple[float, float]:
    """``(scale, shift)`` maximising the likelihood of ``y ~ Bernoulli(sigmoid(scale * z + shift))``.

    Newton's method with backtracking on the two parameters (the problem is convex), with a
    tiny ridge.

    Example:
        >>> gen = torch.Generator().manual_seed(0)
        >>> z = torch.randn(200_000, generator=gen, dtype=torch.float64)
        >>> y = torch.rand(200_000, generator=gen, dtype=torch.float64) < torch.sigmoid(2.0 * z + 1.0)
        >>> [round(v, 1) for v in fit_logistic(z, y)]
        [2.0, 1.0]
    """
    if z.numel() == 0:
        raise ValueError("no evaluable pixels to fit the calibration on")
    features = torch.stack([z.double(), torch.ones_like(z, dtype=torch.float64)], 1)
    target = y.double()

    def loss(theta: torch.Tensor) -> torch.Tensor:  # mean negative log-likelihood, stable form
        logits = features @ theta
        return (torch.nn.functional.softplus(logits) - target * logits).mean() + 5e-7 * theta.square().sum()

    theta = torch.tensor([1.0, 0.0], dtype=torch.float64)
    current = loss(theta)
    for _ in range(steps):
        p = torch.sigmoid(features @ theta)
        grad = features.t() @ (p - target) / len(z) + 1e-6 * theta
        hessian = (features * (p * (1 - p))[:, None]).t() @ features / len(z) + 1e-6 * torch.eye(2, dtype=torch.float64)
        step = torch.linalg.solve(hessian, grad)
        size = 1.0  # backtracking: a full Newton step can overshoot far from the optimum
        while size > 1e-4 and loss(theta - size * step) > current:
            size /= 2
        theta = theta - size * step
        previous, current = current, loss(theta)
        if (size * step).abs().max() < 1e-8 or previous - current < 1e-12:
            break
    return float(theta[0]), float(theta[1])


@torch.no_grad()
def fit_p_out_calibration(
    refiner: BayesianRefiner, records: Iterable[dict], max_disparity: int, outlier_px: float = 1.0
) -> tuple[float, float]:
    """The Platt map ``(scale, shift)`` for ``refiner`` from validation records.

    Args:
        refiner: a trained refiner with an outlier branch.
        records: matched validation items (:class:`~kstereo.data.cache.MatchedCache` records:
            ``d_raw``, ``cost_volume``, ``support``, ``disparity``, optional ``cues`` and
            ``occlusion``); never a test split.
        max_disparity: the matcher's range (pixels closer to the left border are not evaluable).
        outlier_px: an outlier is off by more than this (px).

    Raises:
        ValueError: the refiner has no outlier branch, no record has an evaluable pixel, or
            ``p_out`` does not rank outliers (the fitted scale is not positive).

    Example:
        >>> from kstereo.data.cache import match_item
        >>> from kstereo.data.render import render_scene, scaled_config
        >>> from kstereo.inference.weights import load_refiner, shipped_weights
        >>> from kstereo.matching import HierarchicalZNCCMatcher
        >>> scene = render_scene(1_000_000, scaled_config(48, 64, supersample=1))
        >>> record = match_item({**scene, "name": "val"}, HierarchicalZNCCMatcher(20, levels=2), cues=True)
        >>> scale, shift = fit_p_out_calibration(load_refiner(shipped_weights())[0], [record], 20)
        >>> scale > 0
        True
    """
    if not refiner.has_outlier_branch:
        raise ValueError("a refiner without an outlier branch has no p_out to calibrate")
    evidence = [outlier_evidence(refiner, r, max_disparity, outlier_px) for r in records]
    z = torch.cat([e[0] for e in evidence]) if evidence else torch.zeros(0)
    y = torch.cat([e[1] for e in evidence]) if evidence else torch.zeros(0, dtype=torch.bool)
    scale, shift = fit_logistic(z, y)
    if scale <= 0:
        raise ValueError(f"p_out does not rank outliers on this data (fitted scale {scale:.3f} <= 0)")
    return scale, shift
