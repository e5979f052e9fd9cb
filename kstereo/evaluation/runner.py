"""Run every method on every pair and pool the metrics: :func:`evaluate_pairs`."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import torch

from kstereo.core.checks import check_probability
from kstereo.evaluation.baselines import baseline_predictions, left_right_difference, opencv_sgbm
from kstereo.evaluation.metrics import (
    ause,
    calibration,
    disparity_metrics,
    error_budget,
    sparsification,
    subpixel_gain,
)
from kstereo.evaluation.per_image import image_row, method_row
from kstereo.matching import HierarchicalZNCCMatcher
from kstereo.matching.cues import cue_map
from kstereo.matching.discontinuities import FULL_SEARCH_REACH, MIN_PEAK_MARGIN, check_screens, screen_p_out
from kstereo.matching.discontinuities import discontinuity_margin as discontinuity_margin_for
from kstereo.matching.propagation import propagate_match
from kstereo.matching.verification import MIN_FULL_SEARCH_MARGIN, full_search_margin, verification_range
from kstereo.models import BayesianRefiner, FusedRefiner

__all__ = ["Evaluation", "evaluate_pairs"]

PARABOLA = "cost interp. (parabola)"
MAPS_KEPT = 2  # pairs whose full maps are kept for the figures


@dataclass
class Evaluation:
    """What :func:`evaluate_pairs` measured.

    Attributes:
        results: JSON-ready tables: ``methods`` (pooled metrics per method),
            ``on_refiner_validated`` (every method's MAE on each refiner's validated pixels),
            ``generalisation`` (gross shares, sub-pixel gain, ECE per refiner),
            ``generalisation_in_range`` (the same on the pixels whose ground truth lies within
            the search range: a surface nearer than the range cannot be matched) and
            ``beyond_range_share`` (the share of evaluable pixels whose ground truth is not),
            ``error_budget`` (per refiner, each error bin's part of the validated MAE,
            :func:`~kstereo.evaluation.metrics.error_budget`), ``calibration`` (reliability
            bins), ``sparsification``, ``per_image`` (a row per refiner and image),
            ``per_image_methods`` (every method's MAE per image) and ``threshold``.
        maps: the first pairs' maps (left image, ground truth, predictions, p_out) for figures.
    """

    results: dict
    maps: list[dict] = field(default_factory=list)


@dataclass
class _Pooled:
    """Flat per-pixel values of all pairs, per method: errors at the input's resolution."""

    errors: dict[str, list[torch.Tensor]] = field(default_factory=dict)
    p_out: dict[str, list[torch.Tensor]] = field(default_factory=dict)
    # p_out where a pixel may be validated, inf near the raw map's discontinuities
    p_screened: dict[str, list[torch.Tensor]] = field(default_factory=dict)
    scale: list[torch.Tensor] = field(default_factory=list)
    known: list[torch.Tensor] = field(default_factory=list)
    # ground truth within the pair's search range 0..max_disparity (a surface nearer than the
    # range cannot be matched: its pixels are scored, and also reported apart)
    in_range: list[torch.Tensor] = field(default_factory=list)
    confidence: dict[str, list[torch.Tensor]] = field(default_factory=dict)

    def add(self, table: dict[str, list[torch.Tensor]], name: str, value: torch.Tensor) -> None:
        table.setdefault(name, []).append(value.flatten())

    def cat(self) -> tuple[dict, dict, torch.Tensor, torch.Tensor, dict, dict]:
        def joined(table: dict) -> dict:
            return {k: torch.cat(v) for k, v in table.items()}

        return (
            joined(self.errors),
            joined(self.p_out),
            torch.cat(self.scale),
            torch.cat(self.known),
            joined(self.confidence),
            joined(self.p_screened),
        )


def _ground_truth(pair: dict, index: int, max_disparity: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(gt, evaluable)`` of one pair, :math:`(1, 1, H, W)`; pixels not evaluated hold ``inf``.

    Evaluable: finite positive ground truth, inside the pair's ``mask`` (non-occluded where
    known) and with the whole search range inside the frame (``x >= max_disparity``).
    """
    missing = [k for k in ("left", "right", "disparity") if k not in pair]
    if missing:
        raise ValueError(f"pair {index} lacks {', '.join(missing)}")
    gt = pair["disparity"][None]
    columns = torch.arange(gt.shape[-1]).view(1, 1, 1, -1)
    known = torch.isfinite(gt) & (gt > 0) & (columns >= max_disparity)
    if pair.get("mask") is not None:
        known = known & pair["mask"][None].bool()
    return torch.where(known, gt, torch.full_like(gt, math.inf)), known


def _summarise_method(err: torch.Tensor, scale: torch.Tensor, known: torch.Tensor, p: torch.Tensor | None, t: float):
    scaled = torch.where(known, err * scale, torch.full_like(err, math.inf))
    metrics = disparity_metrics(scaled, torch.zeros_like(err), p, t, known & torch.isfinite(err))
    if p is None:  # methods that invalidate pixels themselves (SGBM): their own density
        metrics["density"] = float((known & torch.isfinite(err)).sum() / known.sum().clamp_min(1))
    return metrics


def _generalisation(name: str, pooled: tuple, t: float, ause_p_out: float, ece: float) -> dict[str, float]:
    """One refiner's generalisation figures over the evaluable pixels ``pooled[3]``, beside the
    AUSE and ECE of its ``p_out`` there."""
    errors, _, scale, known, _, screened = pooled
    err = errors[name]
    validated = known & (screened[name] <= t)
    share = validated.sum().clamp_min(1)
    return {
        "mae_validated": float((err * scale)[validated].mean()) if validated.any() else float("nan"),
        "density": float(validated.sum() / known.sum().clamp_min(1)),
        "gross1_validated": float(((err > 1) & validated).sum() / share),
        "gross2_validated": float(((err > 2) & validated).sum() / share),
        "subpixel_gain": subpixel_gain(err, errors[PARABOLA], errors["integer ZNCC"], validated),
        "ause": ause_p_out,
        "ece": ece,
    }


def _generalisation_within(name: str, pooled: tuple, t: float) -> dict[str, float]:
    """:func:`_generalisation` over other evaluable pixels ``pooled[3]``: only ``p_out``'s AUSE
    and calibration are computed, not the other confidences' sparsification curves."""
    errors, p_outs, scale, known = pooled[:4]
    err, p = errors[name], p_outs[name]
    reliability = calibration(p[known], err[known] > 1.0)
    return _generalisation(name, pooled, t, ause((err * scale)[known], p[known]), reliability["ece"])


def _summarise_refiner(name: str, pooled: tuple, t: float) -> dict[str, dict]:
    """The generalisation figures, calibration and sparsification of one refiner (validated:
    ``p_out <= t`` away from discontinuities; calibration and sparsification: ``p_out`` itself)
    over the evaluable pixels ``pooled[3]``."""
    errors, p_outs, scale, known, confidence, screened = pooled
    err, p = errors[name], p_outs[name]
    validated = known & (screened[name] <= t)
    curves = {"p_out": p[known], **{k: v[known] for k, v in confidence.items()}}
    scaled = (err * scale)[known]
    sparsify = {k: {"ause": ause(scaled, u), "curve": sparsification(scaled, u).tolist()} for k, u in curves.items()}
    sparsify["oracle"] = {"curve": sparsification(scaled, scaled).tolist()}
    reliability = calibration(p[known], err[known] > 1.0)
    return {
        "on_refiner_validated": {
            k: float((e * scale)[validated & torch.isfinite(e)].mean()) if validated.any() else float("nan")
            for k, e in errors.items()
        },
        "generalisation": _generalisation(name, pooled, t, sparsify["p_out"]["ause"], reliability["ece"]),
        "error_budget": error_budget(err, validated, scale),
        "calibration": reliability,
        "sparsification": sparsify,
    }


def _summarise(pooled: _Pooled, per_image: dict, per_method: dict, t: float) -> dict:
    if not pooled.known:
        raise ValueError("no pairs to evaluate: the dataset is empty")
    tables = pooled.cat()
    errors, _, scale, known, _, screened = tables
    results: dict = {"threshold": t, "methods": {}}
    for name, err in errors.items():
        results["methods"][name] = _summarise_method(err, scale, known, screened.get(name), t)
    for section in ("on_refiner_validated", "generalisation", "error_budget", "calibration", "sparsification"):
        results[section] = {}
    in_range = (*tables[:3], known & torch.cat(pooled.in_range), *tables[4:])
    results["beyond_range_share"] = float(1 - in_range[3].sum() / known.sum().clamp_min(1))
    results["generalisation_in_range"] = {}
    for name in screened:
        for section, value in _summarise_refiner(name, tables, t).items():
            results[section][name] = value
        results["generalisation_in_range"][name] = _generalisation_within(name, in_range, t)
    results["per_image"] = per_image
    results["per_image_methods"] = per_method
    return results


class _Tools:
    """The matcher and SGBM of each maximum disparity the pairs ask for, built once each."""

    def __init__(self, window: int, levels: int, radius: int, propagation: int = 0) -> None:
        self.window, self.levels, self.radius, self.propagation = window, levels, radius, propagation
        self.built: dict[int, tuple] = {}

    def __call__(self, max_disparity: int) -> tuple[HierarchicalZNCCMatcher, object]:
        if max_disparity not in self.built:
            matcher = HierarchicalZNCCMatcher(max_disparity, self.window, self.levels, self.radius)
            self.built[max_disparity] = (matcher, opencv_sgbm(max_disparity))
        return self.built[max_disparity]


def _predict(pair: dict, refiners: dict, tools: _Tools, d_max: int, need_cues: bool):
    """``(match, predictions, p_outs, right-view check, peak margin)`` of one pair: every
    method's disparity, and the ``peak_margin`` cue (``None`` without cues)."""
    left, right = pair["left"][None], pair["right"][None]
    matcher, sgbm = tools(d_max)
    match, cues = matcher.match_with_cues(left, right) if need_cues else (matcher(left, right), None)
    if tools.propagation:
        match, cues = propagate_match(matcher, left, right, match, cues, iterations=tools.propagation)
    preds = baseline_predictions(match, left, right, tools.window, d_max, sgbm)
    p_outs = {}
    for ref_name, refiner in refiners.items():
        # the single-pass prediction; on a CPU the fused path gives it ~5x faster
        predict = FusedRefiner(refiner) if left.device.type == "cpu" else refiner.predict
        out = predict(*match, cues if refiner.cue_channels else None)
        preds[ref_name], p_outs[ref_name] = out.disparity, out.p_out
    peak = None if cues is None else cue_map(cues, "peak_margin")
    return match, preds, p_outs, left_right_difference(matcher, left, right, match.disparity), peak


def _pair_maps(name: str, left: torch.Tensor, gt: torch.Tensor, preds: dict, p_outs: dict) -> dict:
    return {
        "name": name,
        "left": left,
        "gt": gt[0, 0],
        "preds": {k: v[0, 0] for k, v in preds.items()},
        "p_out": {k: v[0, 0] for k, v in p_outs.items()},
    }


def evaluate_pairs(
    pairs: Iterable[dict],
    refiners: dict[str, BayesianRefiner],
    max_disparity: int,
    threshold: float = 0.05,
    window: int = 7,
    levels: int = 3,
    progress: bool = True,
    discontinuity_margin: int | None = None,
    propagation: int = 0,
    min_peak_margin: float = MIN_PEAK_MARGIN,
    min_full_search_margin: float | None = MIN_FULL_SEARCH_MARGIN,
    full_search_reach: int = FULL_SEARCH_REACH,
) -> Evaluation:
    """Run every method on every pair; metrics pooled over all pixels of the set, and per image.

    Pixels count where they are evaluable: finite ground truth, inside the pair's ``mask``
    and with the whole search range inside the frame. Errors are measured at the input's
    resolution; MAE figures are multiplied by each pair's ``scale`` (full-resolution
    Middlebury figures), while gross shares (``|error| > 1, 2 px``), the sub-pixel gain and
    the calibration of ``p_out`` (outlier := ``|error| > 1 px``) use the input's resolution
    (DESIGN, "Judging generalisation"). Per image (:mod:`kstereo.evaluation.per_image`):
    ``per_image`` holds a row per refiner and image (with the search range it had),
    ``per_image_methods`` every method's MAE on each image's evaluable pixels.

    Args:
        pairs: dicts with ``left``, ``right`` (C, H, W) and ``disparity`` (1, H, W, inf where
            unknown); optional ``mask`` (pixels to score), ``scale`` (default 1), ``name`` and
            ``max_disparity`` (this pair's search range, e.g. a Middlebury scene's ``ndisp``).
        refiners: trained refiners by the name they get in the tables.
        max_disparity: the search range of pairs that do not give their own.
        window, levels: matcher settings.
        threshold: p_out threshold of the validated pixels.
        progress: show a progress bar.
        discontinuity_margin: pixels this close to a step of the raw disparity are never
            validated (:class:`~kstereo.inference.StereoPipeline`'s rule); ``None``:
            ``window // 2``; 0: ``p_out`` alone. ECE, reliability and AUSE rate ``p_out`` itself.
        min_peak_margin: pixels whose coarsest-level peak margin is below this are never
            validated (:class:`~kstereo.inference.StereoPipeline`'s ambiguity screen); 0: none.
        min_full_search_margin: pixels whose raw disparity matches worse than this margin
            against the range's best other disparity at full resolution are never validated
            (:func:`~kstereo.matching.verification.full_search_margin`, the pipeline's default
            0); ``None``: no such check.
        full_search_reach: pixels within this many px of one the full-search check refuses are
            never validated either (the pipeline's ``full_search_reach``, default 0).
        propagation: rounds of hypothesis propagation after matching
            (:func:`~kstereo.matching.propagation.propagate_match`); every method then starts
            from the propagated raw map.

    Example:
        >>> from kstereo.data.render import RenderConfig, render_scene
        >>> tiny = RenderConfig(height=32, width=48, min_disparity=2, max_disparity=8, supersample=1)
        >>> pairs = [render_scene(seed, tiny) for seed in (1, 2)]
        >>> run = evaluate_pairs(pairs, {"refiner": BayesianRefiner().eval()}, 12, levels=2, progress=False)
        >>> sorted(run.results["methods"]["refiner"])[:4]
        ['bad0.5_all', 'bad0.5_validated', 'bad1_all', 'bad1_validated']
        >>> len(run.results["per_image"]["refiner"]), sorted(run.results["generalisation"]["refiner"])[:3]
        (2, ['ause', 'density', 'ece'])
    """
    check_probability(threshold, "threshold")
    check_screens(min_peak_margin, min_full_search_margin, full_search_reach)  # before the first pair's work
    margin = discontinuity_margin_for(discontinuity_margin, window)
    radius = next(iter(refiners.values())).radius if refiners else 3
    tools = _Tools(window, levels, radius, propagation)
    need_cues = any(refiner.cue_channels for refiner in refiners.values()) or min_peak_margin > 0
    pooled, per_image, per_method, maps = _Pooled(), {name: [] for name in refiners}, {}, []
    if progress:
        from tqdm import tqdm

        pairs = tqdm(list(pairs), desc="evaluating", unit="pair", disable=None)  # off when not on a terminal
    for index, pair in enumerate(pairs):
        d_max = int(pair.get("max_disparity") or max_disparity)
        gt, known = _ground_truth(pair, index, d_max)
        name, scale = pair.get("name", str(index)), float(pair.get("scale", 1.0))
        match, preds, p_outs, lr_check, peak = _predict(pair, refiners, tools, d_max, need_cues)
        full = None
        if min_full_search_margin is not None:
            d_check = verification_range(d_max, pair["left"].shape[-1])  # as the pipeline: past the range too
            full = full_search_margin(pair["left"][None], pair["right"][None], match.disparity, d_check, window)
        errors = {method: (pred - gt).abs() for method, pred in preds.items()}
        for method, error in errors.items():
            pooled.add(pooled.errors, method, error)
            per_method.setdefault(method, []).append(method_row(name, error, known, scale))
        for ref_name, p in p_outs.items():
            screened = screen_p_out(
                p, match.disparity, margin, peak, min_peak_margin, full, min_full_search_margin, full_search_reach
            )
            pooled.add(pooled.p_out, ref_name, p)
            pooled.add(pooled.p_screened, ref_name, screened)
            row = image_row(name, errors, ref_name, screened, known, scale, threshold)
            per_image[ref_name].append({**row, "max_disparity": d_max})
        pooled.add(pooled.confidence, "ZNCC peak", -match.cost_volume[:, radius])
        pooled.add(pooled.confidence, "left-right check", lr_check)
        pooled.known.append(known.flatten())
        pooled.in_range.append((gt <= d_max).flatten())
        pooled.scale.append(torch.full((known.numel(),), scale))
        if len(maps) < MAPS_KEPT:
            maps.append(_pair_maps(name, pair["left"][0], gt, preds, p_outs))
    results = _summarise(pooled, per_image, per_method, threshold)
    screens = {
        "discontinuity_margin": margin,
        "min_peak_margin": min_peak_margin,
        "min_full_search_margin": min_full_search_margin,
        "full_search_reach": full_search_reach,
    }
    return Evaluation({**results, **screens}, maps)
