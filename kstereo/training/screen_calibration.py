"""Folding the selection's screens into ``p_out``: the evidence of validation pairs and its fit.

The hard screens of :class:`~kstereo.inference.selection.Selection` refuse pixels whatever
``p_out`` says, so ``p_out`` alone is not the map and says nothing of the refused pixels. A
:class:`~kstereo.inference.selection.ScreenCalibration` fitted here turns the screens into
evidence: on the evaluable pixels of validation pairs (renders and real scenes, never a test
split), a logistic regression of ``|d_hat - d_gt| > 1 px`` on the network's logit and the
screens (:func:`~kstereo.inference.selection.screen_features`). The map is then
``p_out <= threshold`` and the threshold means what it says (``docs/results/real_calibration.md``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch

from kstereo.inference.pipeline import StereoPipeline
from kstereo.inference.selection import ScreenCalibration, screen_features
from kstereo.training.calibration import fit_logistic

__all__ = ["ScreenEvidence", "fit_screen_calibration", "screen_evidence"]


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
    from kstereo.evaluation.runner import evaluable_ground_truth

    if pipeline.selection.calibrated:
        raise ValueError("calibrate a pipeline with hard screens: this one folds its screens into p_out already")
    d_max = int(pair.get("max_disparity") or pipeline.max_disparity)
    gt, known = evaluable_ground_truth(pair, repr(pair.get("name", "?")), d_max)  # the pixels evaluation counts
    pipe = pipeline.with_range(d_max)
    device = next(pipe.refiner.parameters()).device
    stage = pipe.match(pair["left"][None].to(device), pair["right"][None].to(device), all_maps=True)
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
        ([1.0, 3.0, -2.0], 3)
    """
    names = tuple(names)
    if "logit" not in names:
        raise ValueError(f"the features must include 'logit' (the network's p_out), got {names}")
    weights = group_weights or dict.fromkeys(groups, 1.0)
    features, outliers, sample_weights = [], [], []
    for group, evidence in groups.items():
        pixels = [e for e in evidence if len(e.outlier)]
        if not pixels:
            raise ValueError(f"group {group!r} holds no evaluable pixel")
        for e in pixels:
            if e.features.shape[1:] != (len(names),):
                raise ValueError(f"pair {e.name!r}: {tuple(e.features.shape)} features for {len(names)} names")
            features.append(e.features)
            outliers.append(e.outlier)
            share = weights[group] / len(pixels) / len(e.outlier)
            sample_weights.append(torch.full((len(e.outlier),), share, dtype=torch.float64))
    # fit_logistic's first column gets the weight it returns first, then the bias: put the logit first
    order = [names.index("logit")] + [i for i, n in enumerate(names) if n != "logit"]
    theta = fit_logistic(torch.cat(features)[:, order], torch.cat(outliers), sample_weight=torch.cat(sample_weights))
    by_name = dict(zip([names[i] for i in order], (theta[0], *theta[2:]), strict=True))
    selection, window = pipeline.selection, pipeline.matcher.window
    return ScreenCalibration(
        names,
        tuple(by_name[n] for n in names),
        theta[1],
        selection.margin(window),
        selection.min_full_search_margin,
        selection.reach(window),
    )
