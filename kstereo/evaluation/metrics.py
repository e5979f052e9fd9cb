"""Disparity metrics: validated MAE, density, bad-x rates, sparsification, AUSE, the sub-pixel
gain and the calibration of p_out."""

from __future__ import annotations

import torch

from kstereo.core.checks import check_probability

__all__ = ["ause", "calibration", "disparity_metrics", "sparsification", "subpixel_gain"]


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
