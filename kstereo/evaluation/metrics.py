"""Disparity metrics: validated MAE, density, bad-x rates, sparsification, AUSE, the sub-pixel
gain, the error budget of a validated MAE and the calibration of p_out."""

from __future__ import annotations

import torch

from kstereo.core.checks import check_probability

__all__ = [
    "BUDGET_EDGES",
    "ause",
    "calibration",
    "disparity_metrics",
    "error_budget",
    "sparsification",
    "subpixel_gain",
]

#: Upper edges (px, at the input's resolution) of :func:`error_budget`'s bins; the last bin is open.
BUDGET_EDGES = (0.5, 1.0, 2.0, 8.0)


def disparity_metrics(
    prediction: torch.Tensor,
    target: torch.Tensor,
    p_out: torch.Tensor | None = None,
    threshold: float = 0.05,
    mask: torch.Tensor | None = None,
    scale: float = 1.0,
) -> dict[str, float]:
    """MAE on validated pixels (``p_out <= threshold``), density, MAE on all, bad-0.5/1/2.

    Pixels count where ``target`` is finite (and ``mask`` is true). Errors are multiplied by
    ``scale`` (2 for Middlebury H, 4 for Q, to report at full resolution); bad-x thresholds
    apply to the scaled error. Without ``p_out`` every pixel is validated.

    Example:
        >>> gt = torch.tensor([[1.0, 2.0, float("inf"), 4.0]])
        >>> m = disparity_metrics(gt + torch.tensor([[0.1, 0.3, 0.0, 3.0]]), gt, torch.tensor([[0.0, 0.0, 0.0, 0.9]]))
        >>> round(m["mae_validated"], 3), round(m["density"], 3), round(m["mae_all"], 3)
        (0.2, 0.667, 1.133)
    """
    if prediction.shape != target.shape:
        raise ValueError(f"prediction {tuple(prediction.shape)} and target {tuple(target.shape)} must match")
    check_probability(threshold, "threshold")
    known = torch.isfinite(target) & torch.isfinite(prediction)
    if mask is not None:
        known = known & mask.bool()
    error = (prediction - target).abs() * scale
    validated = known if p_out is None else known & (p_out <= threshold)
    n_known = int(known.sum())
    n_val = int(validated.sum())

    def mean(sel: torch.Tensor) -> float:
        return float(error[sel].mean()) if sel.any() else float("nan")

    out = {
        "mae_validated": mean(validated),
        "density": n_val / n_known if n_known else float("nan"),
        "mae_all": mean(known),
        "pixels": float(n_known),
    }
    for bad in (0.5, 1.0, 2.0):
        out[f"bad{bad:g}_validated"] = float((error[validated] > bad).float().mean()) if n_val else float("nan")
        out[f"bad{bad:g}_all"] = float((error[known] > bad).float().mean()) if n_known else float("nan")
    return out


def sparsification(error: torch.Tensor, uncertainty: torch.Tensor, steps: int = 20) -> torch.Tensor:
    """Mean error after removing the most uncertain ``k/steps`` share of pixels, k = 0..steps-1.

    Example:
        >>> sparsification(torch.tensor([1.0, 2.0, 3.0, 4.0]), torch.tensor([1.0, 2.0, 3.0, 4.0]), steps=2).tolist()
        [2.5, 1.5]
    """
    error, uncertainty = error.flatten(), uncertainty.flatten()
    order = torch.argsort(uncertainty, descending=True, stable=True)
    sorted_err = error[order]
    n = sorted_err.numel()
    curve = []
    for k in range(steps):
        kept = sorted_err[int(round(n * k / steps)) :]
        curve.append(float(kept.mean()) if kept.numel() else float("nan"))
    return torch.tensor(curve)


def ause(error: torch.Tensor, uncertainty: torch.Tensor, steps: int = 20) -> float:
    """Area between the sparsification curve of ``uncertainty`` and the oracle's (by error)."""
    curve = sparsification(error, uncertainty, steps)
    oracle = sparsification(error, error, steps)
    return float((curve - oracle).mean())


def subpixel_gain(
    error: torch.Tensor, parabola_error: torch.Tensor, raw_error: torch.Tensor, validated: torch.Tensor
) -> float:
    """Parabola MAE over refiner MAE on validated pixels whose raw integer disparity is right.

    Both refine the *same* raw integer disparity there (``|d_raw - d_gt| < 1``), so the ratio
    measures sub-pixel refinement alone: 1 means the refiner only selects pixels.

    Example:
        >>> raw, validated = torch.tensor([0.4, 0.2, 3.0]), torch.ones(3, dtype=torch.bool)
        >>> subpixel_gain(torch.tensor([0.1, 0.1, 0.0]), torch.tensor([0.3, 0.1, 9.0]), raw, validated)
        2.0
    """
    kept = validated & (raw_error < 1.0) & torch.isfinite(error) & torch.isfinite(parabola_error)
    if not kept.any():
        return float("nan")
    return float(parabola_error[kept].mean() / error[kept].mean().clamp_min(1e-12))


def error_budget(
    error: torch.Tensor, validated: torch.Tensor, scale: float | torch.Tensor = 1.0, edges: tuple = BUDGET_EDGES
) -> dict:
    """Where a validated MAE comes from: each error bin's share of the validated pixels and its
    part of the MAE.

    The bins are ``[0, e_1), [e_1, e_2), ..., [e_k, inf)`` of the error at the input's
    resolution (the gross shares' scale); the parts are in ``scale`` units (the MAE's) and add
    up to the validated MAE. ``mae_within_1px`` is the MAE of the validated pixels off by at
    most 1 px: the MAE if every gross error were refused, which no screen of outliers can
    take below.

    Args:
        error: absolute error at the input's resolution; pixels where it is not finite are left out.
        validated: pixels that count.
        scale: factor to the reporting resolution (4 for quarter-resolution Middlebury), a number
            or a tensor broadcast with ``error``.
        edges: increasing upper edges of every bin but the last.

    Returns:
        ``{"bins": [[low, high, share, part], ...], "mae": ..., "mae_within_1px": ...}``, NaN
        figures (and shares) where no pixel is validated.

    Raises:
        ValueError: if the shapes differ or ``edges`` is empty, not increasing or not positive.

    Shape:
        - error, validated: any shape, the same for both (``scale`` broadcast to it)

    Example:
        >>> err = torch.tensor([0.1, 0.3, 0.7, 12.0])
        >>> budget = error_budget(err, torch.ones(4, dtype=torch.bool))
        >>> [round(part, 3) for *_, part in budget["bins"]], round(budget["mae"], 3), round(budget["mae_within_1px"], 3)
        ([0.1, 0.175, 0.0, 0.0, 3.0], 3.275, 0.367)
    """
    if error.shape != validated.shape:
        raise ValueError(f"error {tuple(error.shape)} and validated {tuple(validated.shape)} must have the same shape")
    edges = tuple(float(e) for e in edges)
    if not edges or edges[0] <= 0 or any(b <= a for a, b in zip(edges, edges[1:], strict=False)):
        raise ValueError(f"edges must be positive and increasing, got {edges}")
    kept = validated.bool() & torch.isfinite(error)
    err = error[kept].double()
    scaled = (error * scale)[kept].double() if torch.is_tensor(scale) else err * float(scale)
    n = err.numel()
    nan = float("nan")
    bins = []
    for low, high in zip((0.0, *edges), (*edges, float("inf")), strict=True):
        inside = (err >= low) & (err < high)
        share = float(inside.sum()) / n if n else nan
        bins.append([low, high, share, float(scaled[inside].sum()) / n if n else nan])
    within = err <= 1.0
    return {
        "bins": bins,
        "mae": float(scaled.mean()) if n else nan,
        "mae_within_1px": float(scaled[within].mean()) if within.any() else nan,
    }


def calibration(p_out: torch.Tensor, outlier: torch.Tensor, bins: int = 10) -> dict:
    """Reliability of ``p_out`` read as the probability of ``outlier`` (e.g. ``|error| > 1 px``).

    Returns:
        ``ece``: the bin-size-weighted mean of ``|mean p_out - outlier rate|`` over ``bins``
        equal bins of [0, 1]; ``bins``: per bin ``[mean p_out, outlier rate, pixels]`` (NaN
        rates for empty bins), for the reliability diagram.

    Example:
        >>> p = torch.tensor([0.0, 0.0, 0.9, 0.9])
        >>> round(calibration(p, torch.tensor([False, False, True, False]))["ece"], 3)
        0.2
    """
    p_out, outlier = p_out.flatten().float(), outlier.flatten().float()
    index = (p_out * bins).long().clamp(0, bins - 1)
    count = torch.bincount(index, minlength=bins).double()
    mean_p = torch.bincount(index, p_out.double(), minlength=bins) / count
    rate = torch.bincount(index, outlier.double(), minlength=bins) / count
    filled = count > 0
    ece = float(((mean_p - rate).abs()[filled] * count[filled]).sum() / count.sum().clamp_min(1))
    return {"ece": ece, "bins": torch.stack([mean_p, rate, count], 1).tolist()}
