"""Run every method on every pair and pool the metrics: :func:`evaluate_pairs`.

Each refiner runs as a :class:`~kstereo.inference.StereoPipeline`: the figures are those of
the map the pipeline gives users, with its matcher, its refiner's single-pass prediction and
its :class:`~kstereo.inference.selection.Selection`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace

import torch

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
from kstereo.inference.pipeline import MatchStage, PipelineResult, StereoPipeline

__all__ = ["Evaluation", "evaluable_ground_truth", "evaluate_pairs", "labelled_stage"]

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
            ``per_image_methods`` (every method's MAE per image), ``per_scene`` (each pair's
            ``generalisation`` figures per refiner, by pair name), ``selection`` (each refiner's
            selection settings and matcher) and, from the first refiner's selection,
            ``threshold`` and the screens.
        maps: the first pairs' maps (left image, ground truth, predictions, p_out and each
            refiner's ``validated`` mask) for figures.
    """

    results: dict
    maps: list[dict] = field(default_factory=list)


@dataclass
class _Pixels:
    """Flat per-pixel values of all pairs, per method: errors at the input's resolution."""

    errors: dict[str, torch.Tensor]
    p_out: dict[str, torch.Tensor]
    # p_out where the selection's screens let a pixel be validated, inf elsewhere
    screened: dict[str, torch.Tensor]
    scale: torch.Tensor
    known: torch.Tensor
    confidence: dict[str, torch.Tensor]

    def validated(self, name: str, t: float) -> torch.Tensor:
        return self.known & (self.screened[name] <= t)

    def part(self, start: int, end: int) -> _Pixels:
        """The pixels ``start:end`` (one pair's)."""

        def cut(table: dict) -> dict:
            return {k: v[start:end] for k, v in table.items()}

        return _Pixels(
            cut(self.errors),
            cut(self.p_out),
            cut(self.screened),
            self.scale[start:end],
            self.known[start:end],
            cut(self.confidence),
        )


@dataclass
class _Pooled:
    """Per-pair values of every pair, gathered for :class:`_Pixels`."""

    errors: dict[str, list[torch.Tensor]] = field(default_factory=dict)
    p_out: dict[str, list[torch.Tensor]] = field(default_factory=dict)
    screened: dict[str, list[torch.Tensor]] = field(default_factory=dict)
    scale: list[torch.Tensor] = field(default_factory=list)
    known: list[torch.Tensor] = field(default_factory=list)
    # ground truth within the pair's search range 0..max_disparity (a surface nearer than the
    # range cannot be matched: its pixels are scored, and also reported apart)
    in_range: list[torch.Tensor] = field(default_factory=list)
    confidence: dict[str, list[torch.Tensor]] = field(default_factory=dict)
    names: list[str] = field(default_factory=list)

    def add(self, table: dict[str, list[torch.Tensor]], name: str, value: torch.Tensor) -> None:
        table.setdefault(name, []).append(value.flatten().cpu())

    def pixels(self) -> _Pixels:
        def joined(table: dict) -> dict:
            return {k: torch.cat(v) for k, v in table.items()}

        return _Pixels(
            errors=joined(self.errors),
            p_out=joined(self.p_out),
            screened=joined(self.screened),
            scale=torch.cat(self.scale),
            known=torch.cat(self.known),
            confidence=joined(self.confidence),
        )


def evaluable_ground_truth(pair: dict, index: int | str, max_disparity: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(gt, evaluable)`` of one pair, :math:`(1, 1, H, W)`; pixels not evaluated hold ``inf``.

    Evaluable: finite positive ground truth, inside the pair's ``mask`` (non-occluded where
    known) and with the whole search range inside the frame (``x >= max_disparity``). The one
    definition of the pixels every figure counts (evaluation, calibration fits).

    Raises:
        ValueError: the pair lacks ``left``, ``right`` or ``disparity`` (named by ``index``).

    Example:
        >>> pair = {"left": None, "right": None, "disparity": torch.tensor([[[0.0, 2.0, 3.0, 4.0]]])}
        >>> gt, known = evaluable_ground_truth(pair, 0, max_disparity=2)
        >>> known.flatten().tolist(), gt.flatten().tolist()
        ([False, False, True, True], [inf, inf, 3.0, 4.0])
        >>> evaluable_ground_truth({"left": None}, "scene_a", 2)
        Traceback (most recent call last):
        ...
        ValueError: pair scene_a lacks right, disparity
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


@torch.no_grad()
def labelled_stage(
    pipeline: StereoPipeline, pair: dict
) -> tuple[StereoPipeline, MatchStage, torch.Tensor, torch.Tensor]:
    """A labelled pair through ``pipeline``, for fits that read its ground truth: the pipeline
    searched to the pair's own ``max_disparity`` where it gives one, its matching stage with
    every map (``all_maps``) on the refiner's device, and :func:`evaluable_ground_truth`'s
    ``(gt, evaluable)`` for that range (on the pair's device).

    Shape:
        - pair: ``left``, ``right`` :math:`(C, H, W)`, ``disparity`` :math:`(1, H, W)`
        - Output: the ranged pipeline, the stage, gt and evaluable :math:`(1, 1, H, W)`

    Raises:
        ValueError: the pair lacks ``left``, ``right`` or ``disparity``.

    Example:
        >>> from kstereo.data.render import RenderConfig, render_scene
        >>> from kstereo.models import BayesianRefiner
        >>> pair = render_scene(3, RenderConfig(height=40, width=64, min_disparity=2, max_disparity=10, supersample=1))
        >>> pipe, stage, gt, known = labelled_stage(StereoPipeline(BayesianRefiner(radius=2), 14, levels=2), pair)
        >>> pipe.max_disparity, tuple(stage.match.disparity.shape), bool(known[..., :14].any())
        (14, (1, 1, 40, 64), False)
    """
    d_max = int(pair.get("max_disparity") or pipeline.max_disparity)
    gt, known = evaluable_ground_truth(pair, repr(pair.get("name", "?")), d_max)
    pipe = pipeline.with_range(d_max)
    device = next(pipe.refiner.parameters()).device
    stage = pipe.match(pair["left"][None].to(device), pair["right"][None].to(device), all_maps=True)
    return pipe, stage, gt, known


def _summarise_method(err: torch.Tensor, scale: torch.Tensor, known: torch.Tensor, p: torch.Tensor | None, t: float):
    scaled = torch.where(known, err * scale, torch.full_like(err, math.inf))
    metrics = disparity_metrics(scaled, torch.zeros_like(err), p, t, known & torch.isfinite(err))
    if p is None:  # methods that invalidate pixels themselves (SGBM): their own density
        metrics["density"] = float((known & torch.isfinite(err)).sum() / known.sum().clamp_min(1))
    return metrics


def _generalisation(name: str, px: _Pixels, t: float, ause_p_out: float, ece: float) -> dict[str, float]:
    """One refiner's generalisation figures over the evaluable pixels, beside the AUSE and ECE
    of its ``p_out`` there."""
    err = px.errors[name]
    validated = px.validated(name, t)
    share = validated.sum().clamp_min(1)
    return {
        "mae_validated": float((err * px.scale)[validated].mean()) if validated.any() else float("nan"),
        "density": float(validated.sum() / px.known.sum().clamp_min(1)),
        "gross1_validated": float(((err > 1) & validated).sum() / share),
        "gross2_validated": float(((err > 2) & validated).sum() / share),
        "subpixel_gain": subpixel_gain(err, px.errors[PARABOLA], px.errors["integer ZNCC"], validated),
        "ause": ause_p_out,
        "ece": ece,
    }


def _generalisation_within(name: str, px: _Pixels, t: float) -> dict[str, float]:
    """:func:`_generalisation` over other evaluable pixels: only ``p_out``'s AUSE and
    calibration are computed, not the other confidences' sparsification curves."""
    err, p, known = px.errors[name], px.p_out[name], px.known
    reliability = calibration(p[known], err[known] > 1.0)
    return _generalisation(name, px, t, ause((err * px.scale)[known], p[known]), reliability["ece"])


def _summarise_refiner(name: str, px: _Pixels, t: float) -> dict[str, dict]:
    """The generalisation figures, calibration and sparsification of one refiner (validated:
    the pipeline's selection; calibration and sparsification: ``p_out`` itself) over the
    evaluable pixels."""
    err, p, known = px.errors[name], px.p_out[name], px.known
    validated = px.validated(name, t)
    curves = {"p_out": p[known], **{k: v[known] for k, v in px.confidence.items()}}
    scaled = (err * px.scale)[known]
    sparsify = {k: {"ause": ause(scaled, u), "curve": sparsification(scaled, u).tolist()} for k, u in curves.items()}
    sparsify["oracle"] = {"curve": sparsification(scaled, scaled).tolist()}
    reliability = calibration(p[known], err[known] > 1.0)
    return {
        "on_refiner_validated": {
            k: float((e * px.scale)[validated & torch.isfinite(e)].mean()) if validated.any() else float("nan")
            for k, e in px.errors.items()
        },
        "generalisation": _generalisation(name, px, t, sparsify["p_out"]["ause"], reliability["ece"]),
        "error_budget": error_budget(err, validated, px.scale),
        "calibration": reliability,
        "sparsification": sparsify,
    }


def _summarise(pooled: _Pooled, per_image: dict, per_method: dict, thresholds: dict[str, float]) -> dict:
    if not pooled.known:
        raise ValueError("no pairs to evaluate: the dataset is empty")
    px = pooled.pixels()
    first = next(iter(thresholds.values()))
    results: dict = {"methods": {}}
    for name, err in px.errors.items():
        p = px.screened.get(name)
        results["methods"][name] = _summarise_method(err, px.scale, px.known, p, thresholds.get(name, first))
    for section in ("on_refiner_validated", "generalisation", "error_budget", "calibration", "sparsification"):
        results[section] = {}
    in_range = replace(px, known=px.known & torch.cat(pooled.in_range))
    results["beyond_range_share"] = float(1 - in_range.known.sum() / px.known.sum().clamp_min(1))
    results["generalisation_in_range"] = {}
    for name, t in thresholds.items():
        for section, value in _summarise_refiner(name, px, t).items():
            results[section][name] = value
        results["generalisation_in_range"][name] = _generalisation_within(name, in_range, t)
    results["per_image"] = per_image
    results["per_image_methods"] = per_method
    results["per_scene"] = _per_scene(px, pooled, thresholds)
    return results


def _per_scene(px: _Pixels, pooled: _Pooled, thresholds: dict[str, float]) -> dict[str, dict[str, dict]]:
    """Each pair's generalisation figures per refiner (the pooled ones, on its pixels alone)."""
    scenes: dict[str, dict[str, dict]] = {}
    start = 0
    for name, known in zip(pooled.names, pooled.known, strict=True):
        part = px.part(start, start + known.numel())
        start += known.numel()
        if part.known.any():
            scenes[name] = {ref: _generalisation_within(ref, part, t) for ref, t in thresholds.items()}
    return scenes


class _Ranges:
    """Each pipeline at each search range the pairs ask for, and SGBM per range, built once each."""

    def __init__(self, pipelines: dict[str, StereoPipeline]) -> None:
        self.pipelines = pipelines
        self.built: dict[int, tuple[dict[str, StereoPipeline], object]] = {}

    def __call__(self, max_disparity: int) -> tuple[dict[str, StereoPipeline], object]:
        if max_disparity not in self.built:
            ranged = {name: pipe.with_range(max_disparity) for name, pipe in self.pipelines.items()}
            self.built[max_disparity] = (ranged, opencv_sgbm(max_disparity))
        return self.built[max_disparity]


def _run_pipelines(pipelines: dict[str, StereoPipeline], left: torch.Tensor, right: torch.Tensor):
    """Every pipeline's result on one pair. Pipelines of the same matcher share one matching
    stage (with every map any selection reads); those that also refine alike share the
    refiner's output and differ in their selection alone."""
    stages: dict[tuple, object] = {}
    predictions: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}
    results: dict[str, PipelineResult] = {}
    for name, pipe in pipelines.items():
        key = pipe.matching_key
        if key not in stages:
            stages[key] = pipe.match(left, right, all_maps=True)
        refined = (key, pipe.refining_key)
        if refined not in predictions:
            # every pixel: the figures rate the network's p_out and disparity wherever the
            # ground truth is known, not only where the map could validate them
            predictions[refined] = pipe.predict(stages[key], everywhere=True)
        results[name] = pipe.select(stages[key], *predictions[refined])
    return results


def _pair_maps(name: str, left: torch.Tensor, gt: torch.Tensor, preds: dict, results: dict) -> dict:
    return {
        "name": name,
        "left": left,
        "gt": gt[0, 0],
        "preds": {k: v[0, 0] for k, v in preds.items()},
        "p_out": {k: r.p_out[0, 0] for k, r in results.items()},
        "validated": {k: r.validated[0, 0] for k, r in results.items()},
    }


def evaluate_pairs(
    pairs: Iterable[dict],
    pipelines: dict[str, StereoPipeline],
    max_disparity: int | None = None,
    progress: bool = True,
) -> Evaluation:
    """Run every method on every pair; metrics pooled over all pixels of the set, and per image.

    Each refiner is a :class:`~kstereo.inference.StereoPipeline` (built once per search range
    with :meth:`~kstereo.inference.StereoPipeline.with_range`), so its validated pixels are
    exactly the map the pipeline gives; the peers (integer ZNCC, cost and image interpolation,
    OpenCV SGBM) start from the first pipeline's raw match.

    Pixels count where they are evaluable: finite ground truth, inside the pair's ``mask``
    and with the whole search range inside the frame. Errors are measured at the input's
    resolution; MAE figures are multiplied by each pair's ``scale`` (full-resolution
    Middlebury figures), while gross shares (``|error| > 1, 2 px``), the sub-pixel gain and
    the calibration of ``p_out`` (outlier := ``|error| > 1 px``) use the input's resolution
    (DESIGN, "Judging generalisation"). ECE, reliability and AUSE rate ``p_out`` itself. Per
    image (:mod:`kstereo.evaluation.per_image`): ``per_image`` holds a row per refiner and
    image (with the search range it had), ``per_image_methods`` every method's MAE on each
    image's evaluable pixels.

    Args:
        pairs: dicts with ``left``, ``right`` (C, H, W) and ``disparity`` (1, H, W, inf where
            unknown); optional ``mask`` (pixels to score), ``scale`` (default 1), ``name`` and
            ``max_disparity`` (this pair's search range, e.g. a Middlebury scene's ``ndisp``).
        pipelines: the refiners to evaluate, as pipelines, by the name they get in the tables.
        max_disparity: the search range of pairs that do not give their own; ``None``: the
            first pipeline's.
        progress: show a progress bar.

    Example:
        >>> from kstereo.data.render import RenderConfig, render_scene
        >>> from kstereo.models import BayesianRefiner
        >>> tiny = RenderConfig(height=32, width=48, min_disparity=2, max_disparity=8, supersample=1)
        >>> pairs = [render_scene(seed, tiny) for seed in (1, 2)]
        >>> run = evaluate_pairs(pairs, {"refiner": StereoPipeline(BayesianRefiner(), 12, levels=2)}, progress=False)
        >>> sorted(run.results["methods"]["refiner"])[:4]
        ['bad0.5_all', 'bad0.5_validated', 'bad1_all', 'bad1_validated']
        >>> len(run.results["per_image"]["refiner"]), sorted(run.results["generalisation"]["refiner"])[:3]
        (2, ['ause', 'density', 'ece'])
    """
    if not pipelines:
        raise ValueError("evaluate_pairs needs at least one pipeline (its match also gives the peers' figures)")
    for name, pipe in pipelines.items():
        if not isinstance(pipe, StereoPipeline):
            raise TypeError(f"pipelines[{name!r}] must be a StereoPipeline, got {type(pipe).__name__}")
    first_name, first = next(iter(pipelines.items()))
    default_range = first.max_disparity if max_disparity is None else max_disparity
    if max_disparity is not None:
        pipelines = {name: pipe.with_range(max_disparity) for name, pipe in pipelines.items()}
    ranges = _Ranges(pipelines)
    thresholds = {name: pipe.selection.threshold for name, pipe in pipelines.items()}
    device = next(first.refiner.parameters()).device
    pooled, per_image, per_method, maps = _Pooled(), {name: [] for name in pipelines}, {}, []
    if progress:
        from tqdm import tqdm

        pairs = tqdm(list(pairs), desc="evaluating", unit="pair", disable=None)  # off when not on a terminal
    for index, pair in enumerate(pairs):
        d_max = int(pair.get("max_disparity") or default_range)
        gt, known = evaluable_ground_truth(pair, index, d_max)
        name, scale = pair.get("name", str(index)), float(pair.get("scale", 1.0))
        ranged, sgbm = ranges(d_max)
        left, right = pair["left"][None].to(device), pair["right"][None].to(device)
        results = _run_pipelines(ranged, left, right)
        match, matcher = results[first_name].stage.match, ranged[first_name].matcher
        preds = {k: v.cpu() for k, v in baseline_predictions(match, left, right, matcher.window, d_max, sgbm).items()}
        preds.update({k: r.disparity.cpu() for k, r in results.items()})
        errors = {method: (pred - gt).abs() for method, pred in preds.items()}
        for method, error in errors.items():
            pooled.add(pooled.errors, method, error)
            per_method.setdefault(method, []).append(method_row(name, error, known, scale))
        for ref_name, result in results.items():
            screened = result.screened.cpu()
            pooled.add(pooled.p_out, ref_name, result.p_out)
            pooled.add(pooled.screened, ref_name, screened)
            row = image_row(name, errors, ref_name, screened, known, scale, thresholds[ref_name])
            per_image[ref_name].append({**row, "max_disparity": d_max})
        pooled.add(pooled.confidence, "ZNCC peak", -match.cost_volume[:, matcher.radius])
        pooled.add(pooled.confidence, "left-right check", left_right_difference(matcher, left, right, match.disparity))
        pooled.known.append(known.flatten())
        pooled.names.append(name)
        pooled.in_range.append((gt <= d_max).flatten())
        pooled.scale.append(torch.full((known.numel(),), scale))
        if len(maps) < MAPS_KEPT:
            maps.append(_pair_maps(name, pair["left"][0], gt, preds, {k: _on_cpu(r) for k, r in results.items()}))
    summary = _summarise(pooled, per_image, per_method, thresholds)
    selections = {name: pipe.settings() for name, pipe in pipelines.items()}
    return Evaluation({**summary, **first.selection.settings(first.matcher.window), "selection": selections}, maps)


def _on_cpu(result: PipelineResult) -> PipelineResult:
    return PipelineResult(*(t.cpu() for t in result[:5]))
