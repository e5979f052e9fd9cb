"""Folding the selection's screens into ``p_out``: the evidence of validation pairs and its fit.

The hard screens of :class:`~kstereo.inference.selection.Selection` refuse pixels whatever
``p_out`` says, so ``p_out`` alone is not the map and says nothing of the refused pixels. A
:class:`~kstereo.inference.selection.ScreenCalibration` fitted here turns the screens into
evidence: on the evaluable pixels of validation pairs (renders and real scenes, never a test
split), a logistic regression of ``|d_hat - d_gt| > 1 px`` on the network's logit and the
screens (:func:`~kstereo.inference.selection.screen_features`). The map is then
``p_out <= threshold`` and the threshold means what it says (``docs/results/real_calibration.md``).

:func:`fit_screen_rates` keeps the network's ``p_out`` where no screen refuses the pixel and
gives every screened pixel its cell's measured outlier rate instead, a ``p_out`` the network
cannot change (``docs/results/screen_rates/``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch

from kstereo.inference.pipeline import StereoPipeline
from kstereo.inference.selection import ScreenCalibration, screen_features
from kstereo.training.calibration import fit_logistic

__all__ = ["RATE_EVIDENCE", "ScreenEvidence", "fit_screen_calibration", "fit_screen_rates", "screen_evidence"]

#: The evidence :func:`fit_screen_rates` reads, in this order.
RATE_EVIDENCE = ("near_edge", "beaten", "beaten_reach")


class ScreenEvidence(NamedTuple):
    """One pair's sampled evaluable pixels: ``features`` :math:`(N, F)` (float64) and
    ``outlier`` :math:`(N,)` (bool), with the pair's ``name``."""

    features: torch.Tensor
    outlier: torch.Tensor
    name: str


@torch.no_grad()
def screen_evidence(
    pipeline: StereoPipeline,
    pair: dict,
    names: Sequence[str],
    max_pixels: int | None = 50_000,
    seed: int = 0,
    outlier_px: float = 1.0,
) -> ScreenEvidence:
    """The screen features ``names`` and outlier labels of one pair's evaluable pixels.

    The pipeline matches the pair (searched to its own ``max_disparity`` where it gives one),
    refines it and computes the features with its selection's screen settings. Evaluable:
    finite positive ground truth, inside the pair's ``mask``, the whole search range inside the
    frame. At most ``max_pixels`` of them are kept, drawn with ``seed`` (``None``: all).

    Args:
        pipeline: the pipeline to calibrate, with hard screens (its settings define the features).
        pair: a dict with ``left``, ``right`` (C, H, W), ``disparity`` (1, H, W; ``inf`` or 0
            where unknown), optional ``mask``, ``max_disparity`` and ``name``; never a test pair.
        names: feature names of :data:`~kstereo.inference.selection.SCREEN_FEATURES`.
        max_pixels, seed: the sample's size and draw.
        outlier_px: an outlier is off by more than this (px, at the pair's resolution).

    Raises:
        ValueError: the pair lacks an image or its ground truth, or the pipeline's selection
            is calibrated already (its ``p_out`` holds the screens).

    Example:
        >>> from kstereo.data.render import RenderConfig, render_scene
        >>> from kstereo.inference import Selection
        >>> from kstereo.models import BayesianRefiner
        >>> pair = render_scene(3, RenderConfig(height=40, width=64, min_disparity=2, max_disparity=10, supersample=1))
        >>> pipe = StereoPipeline(BayesianRefiner(radius=2), 14, Selection(screen_calibration=None), levels=2)
        >>> evidence = screen_evidence(pipe, pair, ("logit", "near_edge"), max_pixels=100)
        >>> tuple(evidence.features.shape), evidence.outlier.dtype
        ((100, 2), torch.bool)
    """
    from kstereo.evaluation.runner import labelled_stage

    if pipeline.selection.calibrated:
        raise ValueError("calibrate a pipeline with hard screens: this one folds its screens into p_out already")
    pipe, stage, gt, known = labelled_stage(pipeline, pair)  # the pixels evaluation counts
    disparity, p_out = pipe.predict(stage, everywhere=True)  # the network's p_out at every pixel
    selection, window = pipe.selection, pipe.matcher.window
    features = screen_features(
        p_out.double(),
        stage.match.disparity.double(),
        selection.margin(window),
        tuple(names),
        stage.peak_margin,
        stage.full_search_margin,
        selection.min_full_search_margin,
        selection.reach(window),
        selection.low_side_margin,
        selection.step_jump,
    ).cpu()
    outlier = (disparity.cpu().double() - gt.double()).abs() > outlier_px
    index = known.flatten().nonzero().squeeze(1)
    if max_pixels is not None and len(index) > max_pixels:
        draw = torch.randperm(len(index), generator=torch.Generator().manual_seed(seed))[:max_pixels]
        index = index[draw.sort().values]
    flat = features.permute(0, 2, 3, 1).reshape(-1, features.shape[1])
    return ScreenEvidence(flat[index], outlier.flatten()[index], str(pair.get("name", "")))


def fit_screen_calibration(
    groups: dict[str, Sequence[ScreenEvidence]],
    names: Sequence[str],
    pipeline: StereoPipeline,
    group_weights: dict[str, float] | None = None,
) -> ScreenCalibration:
    """The :class:`~kstereo.inference.selection.ScreenCalibration` of ``names`` that maximises
    the weighted likelihood of the outliers in ``groups`` (e.g. ``{"real": [...], "renders": [...]}``).

    Each pair weighs the same within its group, and each group weighs ``group_weights[group]``
    (default: all groups alike), whatever their pixel counts. The calibration records
    ``pipeline``'s screen settings, which its features were computed with.

    Raises:
        ValueError: ``names`` lacks ``"logit"``, a group is empty or holds no pixel, or a pair's
            features do not have one column per name.

    Example:
        >>> gen = torch.Generator().manual_seed(0)
        >>> z = torch.randn(20_000, 2, generator=gen, dtype=torch.float64)
        >>> z[:, 1] = z[:, 1] > 1  # a screen on 16% of the pixels
        >>> y = torch.rand(20_000, generator=gen, dtype=torch.float64) < torch.sigmoid(z[:, 0] + 3 * z[:, 1] - 2)
        >>> from kstereo.models import BayesianRefiner
        >>> pipe = StereoPipeline(BayesianRefiner(radius=2), 32)
        >>> cal = fit_screen_calibration({"a": [ScreenEvidence(z, y, "a")]}, ("logit", "near_edge"), pipe)
        >>> [round(w, 1) for w in (*cal.weights, cal.bias)], cal.discontinuity_margin
        ([1.0, 3.0, -2.0], 2)
    """
    names = tuple(names)
    if "logit" not in names:
        raise ValueError(f"the features must include 'logit' (the network's p_out), got {names}")
    features, outliers, sample_weights = _weighted_pixels(groups, len(names), group_weights)
    # fit_logistic's first column gets the weight it returns first, then the bias: put the logit first
    order = [names.index("logit")] + [i for i, n in enumerate(names) if n != "logit"]
    theta = fit_logistic(features[:, order], outliers, sample_weight=sample_weights)
    by_name = dict(zip([names[i] for i in order], (theta[0], *theta[2:]), strict=True))
    return ScreenCalibration(names, tuple(by_name[n] for n in names), theta[1], *_screen_settings(pipeline))


def _screen_settings(pipeline: StereoPipeline) -> tuple:
    """``(margin, full-search margin, reach, low-side margin, step jump)`` of the pipeline's selection."""
    selection, window = pipeline.selection, pipeline.matcher.window
    return (selection.margin(window), selection.min_full_search_margin, selection.reach(window),
            selection.low_side_margin, selection.step_jump)  # fmt: skip


def _weighted_pixels(groups: dict[str, Sequence[ScreenEvidence]], columns: int, group_weights: dict | None):
    """All pairs' features, outliers and weights: each pair the same within its group, each group
    ``group_weights[group]`` (default: alike)."""
    weights = group_weights or dict.fromkeys(groups, 1.0)
    features, outliers, sample_weights = [], [], []
    for group, evidence in groups.items():
        pixels = [e for e in evidence if len(e.outlier)]
        if not pixels:
            raise ValueError(f"group {group!r} holds no evaluable pixel")
        for e in pixels:
            if e.features.shape[1:] != (columns,):
                raise ValueError(f"pair {e.name!r}: {tuple(e.features.shape)} features for {columns} names")
            features.append(e.features)
            outliers.append(e.outlier)
            share = weights[group] / len(pixels) / len(e.outlier)
            sample_weights.append(torch.full((len(e.outlier),), share, dtype=torch.float64))
    return torch.cat(features), torch.cat(outliers), torch.cat(sample_weights)


_RATE_LIMIT = 1e-4  # a cell's rate is kept within [1e-4, 1 - 1e-4]: finite weights


def _logit(rate: float) -> float:
    return math.log(rate / (1 - rate))


def fit_screen_rates(
    groups: dict[str, Sequence[ScreenEvidence]],
    pipeline: StereoPipeline,
    group_weights: dict[str, float] | None = None,
) -> tuple[ScreenCalibration, dict[str, float]]:
    """The network's ``p_out`` where no screen refuses a pixel, and each screened cell's weighted
    outlier rate elsewhere, as a :class:`~kstereo.inference.selection.ScreenCalibration`.

    The cells are the combinations of the screens that refuse a pixel: near an edge, the
    full-search check (``beaten``), its reach, and near an edge together with either. The
    evidence holds the :data:`RATE_EVIDENCE` columns (:func:`screen_evidence`). A cell of two
    screens without pixels takes the larger rate of its screens alone; a screen's own cell without
    pixels, 0.5.

    Returns:
        The calibration (its only network term ``logit*unscreened``, weight 1) and the rate of
        each cell by name, with its weighted share of the pixels (``"share ..."``).

    Raises:
        ValueError: a group is empty or holds no pixel, or a pair's features do not have the
            :data:`RATE_EVIDENCE` columns.

    Example:
        >>> gen = torch.Generator().manual_seed(0)
        >>> z = (torch.rand(40_000, 3, generator=gen) < torch.tensor([0.2, 0.1, 0.0])).double()
        >>> y = torch.rand(40_000, generator=gen) < 0.02 + 0.2 * z[:, 0] + 0.5 * z[:, 1]
        >>> from kstereo.models import BayesianRefiner
        >>> pipe = StereoPipeline(BayesianRefiner(radius=2), 32)
        >>> cal, rates = fit_screen_rates({"a": [ScreenEvidence(z, y, "a")]}, pipe)
        >>> round(rates["near_edge"], 2), round(rates["beaten"], 2), cal.features[0], cal.screened_independent
        (0.21, 0.51, 'logit*unscreened', True)
    """
    features, outliers, weight = _weighted_pixels(groups, len(RATE_EVIDENCE), group_weights)
    near, beaten, reach = (features[:, i] > 0 for i in range(3))
    cells = {
        "near_edge": near & ~beaten & ~reach,
        "beaten": beaten & ~near,
        "beaten_reach": reach & ~near,
        "near_edge*beaten": near & beaten,
        "near_edge*beaten_reach": near & reach,
    }
    total = float(weight.sum())
    rates: dict[str, float] = {}
    for name, cell in cells.items():
        mass = float(weight[cell].sum())
        rates[f"share {name}"] = mass / total
        if mass > 0:
            rates[name] = float((weight * outliers)[cell].sum()) / mass
    for name in cells:  # an empty cell: the larger rate of its screens alone
        if name not in rates:
            parts = [rates.get(part, 0.0) for part in name.split("*")]
            rates[name] = max(parts) if "*" in name else 0.5
    logit = {n: _logit(min(max(rates[n], _RATE_LIMIT), 1 - _RATE_LIMIT)) for n in cells}
    weights = {n: logit[n] for n in ("near_edge", "beaten", "beaten_reach")}
    for pair in ("near_edge*beaten", "near_edge*beaten_reach"):  # the interaction makes the pair's cell its rate
        a, b = pair.split("*")
        weights[pair] = logit[pair] - logit[a] - logit[b]
    names = ("logit*unscreened", *weights)
    calibration = ScreenCalibration(names, (1.0, *weights.values()), 0.0, *_screen_settings(pipeline))
    return calibration, rates
