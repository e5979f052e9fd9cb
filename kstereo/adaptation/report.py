"""Self-supervised figures of a refiner on prepared pairs (no ground truth), and the run's report."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import torch

from kstereo.evaluation.metrics import calibration
from kstereo.inference.pipeline import StereoPipeline
from kstereo.losses.self_supervised import outlier_self_labels, photometric_zncc_cost
from kstereo.models import BayesianRefiner

__all__ = ["FIGURES", "adapted_outputs", "delta_weight", "pooled", "self_supervised_figures", "write_report"]

#: figure -> what it is (the report's legend)
FIGURES = {
    "density": "share of pixels validated",
    "photometric": "mean (1 - ZNCC) / 2 of the validated pixels at the refined disparity (lower: better)",
    "mean_delta": "mean correction delta of the validated pixels (px)",
    "self_label_outliers": "share of validated pixels the self-labels call outliers",
    "self_label_ece": "ECE of p_out against the self-labels (labelled pixels)",
}


def delta_weight(refiner: BayesianRefiner) -> float:
    """The weight of ``|delta|`` in the refiner's evidence calibration of ``p_out`` (0 without one).

    Example:
        >>> delta_weight(BayesianRefiner())
        0.0
    """
    weights = refiner.evidence_weights
    return float(weights.flatten()[-1]) if weights.numel() else 0.0


@torch.no_grad()
def adapted_outputs(record: Mapping, refiner: BayesianRefiner) -> tuple[torch.Tensor, torch.Tensor]:
    """``(disparity, p_out)`` of a refiner that differs from the record's only in its regression branch.

    The regression reads the stored shared features; ``p_out`` differs from the stored one
    only through the ``|delta|`` term of an evidence calibration, whose change is added to
    its logit (exact: the outlier branch's own logit does not depend on the regression).
    """
    was_training = refiner.training
    refiner.eval()
    delta = refiner.regression(record["shared"][None].to(refiner.stem[0].weight.dtype))
    refiner.train(was_training)
    before = record["delta"][None]
    p = record["p_out"][None].clamp(1e-7, 1 - 1e-7)
    logit = torch.log(p) - torch.log1p(-p) + delta_weight(refiner) * (delta.abs() - before.abs())
    return record["d_raw"][None] + delta, torch.sigmoid(logit)


@torch.no_grad()
def self_supervised_figures(
    records: Sequence[Mapping], pipeline: StereoPipeline, refiner: BayesianRefiner | None = None, window: int = 7
) -> list[dict]:
    """Per pair: :data:`FIGURES` before adapting (``refiner`` ``None``: the records' own outputs) or
    of an adapted ``refiner`` (:func:`adapted_outputs`), selected as ``pipeline`` selects, plus
    the counts that pool them. No ground truth is read."""
    rows = []
    for record in records:
        stage = record["stage"]
        if refiner is None:
            disparity, p_out = record["d_raw"][None] + record["delta"][None], record["p_out"][None]
        else:
            disparity, p_out = adapted_outputs(record, refiner)
        validated = pipeline.with_range(record["max_disparity"]).select(stage, disparity, p_out).validated
        left, right = record["left"][None], record["right"][None]
        cost, valid = photometric_zncc_cost(left, right, disparity.to(left.dtype), window)
        masked_cost = cost.where(valid, torch.full_like(cost, float("inf")))
        labels, known = outlier_self_labels(record["lr_difference"][None], masked_cost, stage.full_search_margin)
        measured = validated & valid
        labelled = known & validated
        ece = calibration(p_out[known].float(), labels[known].bool())["ece"] if known.any() else float("nan")
        delta = (disparity - record["d_raw"][None])[validated]
        rows.append({
            "name": record["name"],
            "pixels": validated.numel(),
            "validated": int(validated.sum()),
            "density": float(validated.float().mean()),
            "photometric": float(cost[measured].mean()) if measured.any() else float("nan"),
            "photometric_count": int(measured.sum()),
            "mean_delta": float(delta.mean()) if delta.numel() else float("nan"),
            "self_label_outliers": float(labels[labelled].mean()) if labelled.any() else float("nan"),
            "labelled": int(labelled.sum()),
            "self_label_ece": ece,
            "known": int(known.sum()),
        })  # fmt: skip
    return rows


def pooled(rows: Sequence[Mapping]) -> dict:
    """The figures of all pairs together, each weighted by the pixels it is a mean over.

    Example:
        >>> rows = [{"pixels": 10, "validated": 5, "photometric": 0.1, "photometric_count": 5, "mean_delta": 0.2,
        ...          "self_label_outliers": 0.0, "labelled": 4, "self_label_ece": 0.1, "known": 8},
        ...         {"pixels": 10, "validated": 1, "photometric": 0.4, "photometric_count": 1, "mean_delta": 0.4,
        ...          "self_label_outliers": 1.0, "labelled": 1, "self_label_ece": 0.3, "known": 2}]
        >>> {k: round(v, 3) for k, v in pooled(rows).items()}["photometric"]
        0.15
    """

    def mean(key: str, weight: str) -> float:
        total = sum(r[weight] for r in rows if r[weight])
        return sum(r[key] * r[weight] for r in rows if r[weight]) / total if total else float("nan")

    return {
        "density": sum(r["validated"] for r in rows) / max(sum(r["pixels"] for r in rows), 1),
        "photometric": mean("photometric", "photometric_count"),
        "mean_delta": mean("mean_delta", "validated"),
        "self_label_outliers": mean("self_label_outliers", "labelled"),
        "self_label_ece": mean("self_label_ece", "known"),
    }


def _cell(value: float, digits: int = 4) -> str:
    return "n/a" if value != value else f"{value:.{digits}f}"


def write_report(
    path: str | Path,
    before: Sequence[Mapping],
    after: Sequence[Mapping],
    settings: Mapping,
    curves: str | None,
    command: str,
    seconds: float,
) -> Path:
    """``report.md``: the self-supervised figures before and after, per pair and pooled (atomic)."""
    from kstereo.core.files import atomic_write

    keys = list(FIGURES)
    lines = [
        "# Self-supervised adaptation",
        "",
        f"Command: `{command}`",
        "",
        f"{len(before)} pairs, {seconds:.0f} s in all. No ground truth was read: every figure below is "
        "self-supervised (it says how the pair itself agrees with the map, not how right the map is).",
        "",
        "| figure | meaning |",
        "|---|---|",
        *[f"| {k} | {v} |" for k, v in FIGURES.items()],
        "",
        "## Pooled",
        "",
        "| figure | before | after |",
        "|---|---|---|",
    ]
    pb, pa = pooled(before), pooled(after)
    lines += [f"| {k} | {_cell(pb[k])} | {_cell(pa[k])} |" for k in keys]
    lines += ["", "## Per pair (before -> after)", "", "| pair | " + " | ".join(keys) + " |",
              "|---|" + "---|" * len(keys)]  # fmt: skip
    for b, a in zip(before, after, strict=True):
        cells = [f"{_cell(b[k])} -> {_cell(a[k])}" for k in keys]
        lines.append(f"| {b['name']} | " + " | ".join(cells) + " |")
    if curves:
        lines += ["", "## Learning curves", "", f"![learning curves]({curves})"]
    lines += ["", "## Settings", "", "```yaml", *[f"{k}: {v}" for k, v in settings.items()], "```", ""]
    path = Path(path)
    with atomic_write(path) as tmp:
        tmp.write_text("\n".join(lines))
    return path
