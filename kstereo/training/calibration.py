"""Calibration of ``p_out`` after training: a Platt map fitted on validation data.

The mixture NLL trains ``p_out`` as the weight of a wide Gaussian, not as the probability
that the refined disparity is off by more than a pixel: measured on every render profile,
pixels with ``p_out`` near 0.45 were outliers (``|error| > 1 px``) 90-96% of the time. A
monotone map ``sigmoid(scale * logit(p_out) + shift)`` fitted by logistic regression on the
validation split (never a test split) makes ``p_out <= 0.05`` mean "at most a 5% chance of
an outlier" without touching the weights: the map is a setting of the outlier head
(``BayesianRefiner(p_out_calibration=...)``).

With ``evidence=True`` the same logistic regression also reads the domain-free cues and
``|delta|``: ``p_out`` then knows, beside what the network says, how textured, ambiguous or
fattened the pixel's match looks, which the network was trained to use on one mixture of
domains and the calibration re-weighs on validation data. Measured on the validation scenes
of the unseen render profiles, it lowers the ECE of every one (``docs/results/domains.md``).

The regression has a calibration of its own: trained, the refiner's ``d_hat`` sits above the
ground truth by a few hundredths of a pixel on the pixels it validates (+0.02 to +0.035 px on
the validation scenes of the render profiles, against +0.001 to +0.007 px for parabola
interpolation), so :func:`fit_delta_offset` measures that bias on the validation split and
:func:`shift_delta` removes it from the last regression layer's bias: a weight of the network,
so every path (fused, tiled, ONNX) gets it.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Sequence

import torch

from kstereo.core.checks import check_finite_number, check_probability
from kstereo.models import BayesianRefiner, FusedRefiner
from kstereo.models.settings import evidence_weights

__all__ = [
    "fit_delta_offset",
    "fit_logistic",
    "fit_p_out_calibration",
    "outlier_evidence",
    "regression_bias_key",
    "shift_delta",
    "with_p_out_calibration",
]


def with_p_out_calibration(refiner: BayesianRefiner, calibration: Sequence[float]) -> BayesianRefiner:
    """A copy of ``refiner`` with another ``p_out_calibration`` (the layout of
    :class:`~kstereo.models.BayesianRefiner`'s argument, e.g. :func:`fit_p_out_calibration`'s result).

    Raises:
        ValueError: the refiner has no outlier branch, or ``calibration`` has the wrong length.

    Example:
        >>> from kstereo.models import BayesianRefiner
        >>> with_p_out_calibration(BayesianRefiner(radius=2), (2.0, -1.0)).head.calibration
        (2.0, -1.0)
    """
    if not refiner.has_outlier_branch:
        raise ValueError("a refiner without an outlier branch has no p_out calibration")
    evidence = evidence_weights(calibration, refiner.cue_channels)
    out = copy.deepcopy(refiner)
    out.head.calibration = tuple(float(v) for v in calibration[:2])
    out.evidence_weights = torch.tensor(evidence, dtype=out.evidence_weights.dtype).view(1, -1, 1, 1)
    return out


def _refined_record(refiner: BayesianRefiner, record: dict, max_disparity: int):
    """The refiner on one matched record: ``(output, ground truth, evaluable, cues, d_raw)``, each
    with a batch axis; ``cues`` is ``None`` where the record has none.

    Evaluable: finite ground truth, not occluded (where the record knows), the whole search
    range inside the frame (``x >= max_disparity``).
    """
    cues = record["cues"][None].float() if "cues" in record else None
    inputs = [record[k][None].float() for k in ("d_raw", "cost_volume", "support")]
    out = FusedRefiner(refiner)(*inputs, cues if refiner.cue_channels else None)
    gt = record["disparity"][None]
    columns = torch.arange(gt.shape[-1]).view(1, 1, 1, -1)
    evaluable = torch.isfinite(gt) & (columns >= max_disparity)
    if "occlusion" in record:
        evaluable &= ~record["occlusion"][None].bool()
    return out, gt, evaluable, cues, inputs[0]


def outlier_evidence(
    refiner: BayesianRefiner, record: dict, max_disparity: int, outlier_px: float = 1.0, evidence: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(features, outlier)`` of one matched record's evaluable pixels.

    ``features`` is :math:`(N, 1)`, the head's logit before any calibration, or with
    ``evidence`` :math:`(N, K + 2)`: the logit, the first ``K = cue_channels`` cues and
    ``|delta|``, in the order of :class:`~kstereo.models.BayesianRefiner`'s ``p_out_calibration``.
    Evaluable: finite ground truth, not occluded (where the record knows), the whole search
    range inside the frame (``x >= max_disparity``).
    """
    plain = with_p_out_calibration(refiner, (1.0, 0.0))  # the head's plain sigmoid: no map, no evidence
    out, gt, evaluable, cues, _ = _refined_record(plain, record, max_disparity)
    p = out.p_out.double().clamp(1e-7, 1 - 1e-7)
    maps = [(p / (1 - p)).log()]
    if evidence:
        maps += [cues[:, : refiner.cue_channels].double()] if refiner.cue_channels else []
        maps.append(out.delta.abs().double())
    features = torch.cat(maps, 1).permute(0, 2, 3, 1)[evaluable[:, 0]]
    return features, (out.disparity - gt).abs()[evaluable] > outlier_px


def fit_logistic(
    features: torch.Tensor, y: torch.Tensor, steps: int = 50, sample_weight: torch.Tensor | None = None
) -> tuple[float, ...]:
    """Weights maximising the likelihood of ``y ~ Bernoulli(sigmoid(w . features + b))``.

    ``features`` is :math:`(N,)` or :math:`(N, F)`; the result is ``(w_1, b, w_2, ..., w_F)``:
    for one feature the Platt map's ``(scale, shift)``. Newton's method with backtracking (the
    problem is convex), with a tiny ridge. ``sample_weight`` :math:`(N,)` weighs each sample's
    likelihood (default: all alike).

    Example:
        >>> gen = torch.Generator().manual_seed(0)
        >>> z = torch.randn(200_000, generator=gen, dtype=torch.float64)
        >>> y = torch.rand(200_000, generator=gen, dtype=torch.float64) < torch.sigmoid(2.0 * z + 1.0)
        >>> [round(v, 1) for v in fit_logistic(z, y)]
        [2.0, 1.0]
    """
    if features.shape[0] == 0:
        raise ValueError("no evaluable pixels to fit the calibration on")
    features = features.double().reshape(features.shape[0], -1)
    design = torch.cat([features[:, :1], torch.ones_like(features[:, :1]), features[:, 1:]], 1)
    target = y.double()
    ridge = 1e-6 * torch.eye(design.shape[1], dtype=torch.float64)
    if sample_weight is None:
        sample_weight = torch.ones_like(target)
    if sample_weight.shape != target.shape or not bool((sample_weight >= 0).all()) or float(sample_weight.sum()) <= 0:
        raise ValueError(f"sample_weight must be {tuple(target.shape)}, non-negative and not all 0")
    w = sample_weight.double() / sample_weight.double().sum()

    def loss(theta: torch.Tensor) -> torch.Tensor:  # mean negative log-likelihood, stable form
        logits = design @ theta
        return ((torch.nn.functional.softplus(logits) - target * logits) * w).sum() + 5e-7 * theta.square().sum()

    theta = torch.zeros(design.shape[1], dtype=torch.float64)
    theta[0] = 1.0
    current = loss(theta)
    for _ in range(steps):
        p = torch.sigmoid(design @ theta)
        grad = design.t() @ ((p - target) * w) + 1e-6 * theta
        hessian = (design * (p * (1 - p) * w)[:, None]).t() @ design + ridge
        step = torch.linalg.solve(hessian, grad)
        size = 1.0  # backtracking: a full Newton step can overshoot far from the optimum
        while size > 1e-4 and loss(theta - size * step) > current:
            size /= 2
        theta = theta - size * step
        previous, current = current, loss(theta)
        if (size * step).abs().max() < 1e-8 or previous - current < 1e-12:
            break
    return tuple(float(v) for v in theta)


@torch.no_grad()
def fit_p_out_calibration(
    refiner: BayesianRefiner,
    records: Iterable[dict],
    max_disparity: int,
    outlier_px: float = 1.0,
    evidence: bool = False,
) -> tuple[float, ...]:
    """The Platt map ``(scale, shift)`` for ``refiner`` from validation records; with
    ``evidence``, followed by the weights of the cues and ``|delta|`` (the refiner's
    ``p_out_calibration`` layout), so that ``p_out`` also reads what the cues say of the domain.

    Args:
        refiner: a trained refiner with an outlier branch.
        records: matched validation items (:class:`~kstereo.data.cache.MatchedCache` records:
            ``d_raw``, ``cost_volume``, ``support``, ``disparity``, optional ``cues`` and
            ``occlusion``); never a test split.
        max_disparity: the matcher's range (pixels closer to the left border are not evaluable).
        outlier_px: an outlier is off by more than this (px).
        evidence: also fit weights on the first ``cue_channels`` cues and ``|delta|``.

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
    pairs = [outlier_evidence(refiner, r, max_disparity, outlier_px, evidence) for r in records]
    if not pairs:
        raise ValueError("no evaluable pixels to fit the calibration on")
    weights = fit_logistic(torch.cat([f for f, _ in pairs]), torch.cat([y for _, y in pairs]))
    if weights[0] <= 0:
        raise ValueError(f"p_out does not rank outliers on this data (fitted scale {weights[0]:.3f} <= 0)")
    return weights


def _validated_errors(refiner: BayesianRefiner, record: dict, max_disparity: int, threshold: float, margin: int):
    """Signed ``d_hat - d_gt`` on one record's evaluable pixels that the pipeline's screens it can
    apply without the images validate: ``p_out <= threshold``, away from raw steps and the frame's
    edge, a sound coarsest-level peak margin where the record has the cues."""
    from kstereo.inference.selection import MIN_PEAK_MARGIN, Selection
    from kstereo.matching.cues import cue_map

    out, gt, evaluable, cues, d_raw = _refined_record(refiner, record, max_disparity)
    peak = cue_map(cues, "peak_margin") if cues is not None else None
    peak_screen = MIN_PEAK_MARGIN if peak is not None else 0.0
    selection = Selection(threshold, margin, peak_screen, min_full_search_margin=None, screen_calibration=None)
    validated = evaluable & selection.validated(out.p_out, d_raw, window=2 * margin + 1, peak_margin=peak)
    return (out.disparity - gt)[validated]


@torch.no_grad()
def fit_delta_offset(
    refiner: BayesianRefiner,
    records: Iterable[dict],
    max_disparity: int,
    threshold: float = 0.05,
    margin: int = 3,
    outlier_px: float = 1.0,
) -> float:
    """The median of ``d_hat - d_gt`` on the validated inliers of validation records: the bias
    that :func:`shift_delta` removes.

    Validated as the pipeline does, but for the full-search check (it needs the images):
    ``p_out <= threshold``, more than ``margin`` px from a step of the raw disparity and from the
    frame's edge, a coarsest-level peak margin of at least
    :data:`~kstereo.inference.selection.MIN_PEAK_MARGIN` where the records have the cues.
    Inliers: ``|d_hat - d_gt| <= outlier_px`` (a gross error says nothing of the sub-pixel bias).

    Args:
        refiner: a trained refiner with an outlier branch (its ``p_out`` chooses the pixels).
        records: matched validation items (as for :func:`fit_p_out_calibration`); never a test split.
        max_disparity: the matcher's range.
        threshold, margin: the pipeline's ``threshold`` and ``discontinuity_margin``.
        outlier_px: the largest error counted.

    Raises:
        ValueError: the refiner has no outlier branch, or no record has a validated inlier.

    Example:
        >>> from kstereo.data.cache import match_item
        >>> from kstereo.data.render import profile_pairs
        >>> from kstereo.inference.weights import load_refiner, shipped_weights
        >>> from kstereo.matching import HierarchicalZNCCMatcher
        >>> pairs = profile_pairs("active", 1, 48, 64, split="validation")
        >>> records = [match_item(p, HierarchicalZNCCMatcher(20, levels=2), cues=True) for p in pairs]
        >>> refiner = load_refiner(shipped_weights())[0]
        >>> base, raised = (fit_delta_offset(m, records, 20) for m in (refiner, shift_delta(refiner, -0.2)))
        >>> round(raised - base, 1)  # delta 0.2 px higher everywhere: the bias found is 0.2 px larger
        0.2
    """
    if not refiner.has_outlier_branch:
        raise ValueError("a refiner without an outlier branch has no p_out to choose the validated pixels by")
    check_probability(threshold, "threshold")
    errors = torch.cat(
        [_validated_errors(refiner, r, max_disparity, threshold, margin) for r in records] or [torch.zeros(0)]
    )
    inliers = errors[errors.abs() <= outlier_px]
    if inliers.numel() == 0:
        raise ValueError("no validated pixel within outlier_px of the ground truth to fit the offset on")
    return float(inliers.double().median())


def regression_bias_key(refiner: BayesianRefiner) -> str:
    """The state-dict key of the last regression layer's bias mean (what :func:`shift_delta` changes).

    Example:
        >>> from kstereo.models import BayesianRefiner
        >>> refiner = BayesianRefiner(radius=2)
        >>> key = regression_bias_key(refiner)
        >>> key.endswith(".bias_mu") and key in refiner.state_dict()
        True
    """
    return f"regression.{len(refiner.regression) - 1}.bias_mu"


def shift_delta(refiner: BayesianRefiner, offset: float) -> BayesianRefiner:
    """A copy of ``refiner`` whose ``delta`` is lower by ``offset`` everywhere.

    The last regression layer is a 1x1 convolution, so its bias mean moves ``delta`` by the
    same amount at every pixel, in every pass (Monte-Carlo passes sample around it).

    Example:
        >>> from kstereo.models import BayesianRefiner
        >>> refiner = BayesianRefiner(radius=2).eval()
        >>> inputs = (torch.zeros(1, 1, 8, 8), torch.rand(1, 5, 8, 8), torch.ones(1, 5, 8, 8))
        >>> before, after = refiner(*inputs).delta, shift_delta(refiner, 0.25)(*inputs).delta
        >>> torch.allclose(before - after, torch.full_like(before, 0.25))
        True
    """
    check_finite_number(offset, "offset")
    shifted = copy.deepcopy(refiner)
    with torch.no_grad():
        shifted.regression[-1].bias_mu -= float(offset)
    return shifted
