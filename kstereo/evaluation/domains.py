"""The domain matrix: every refiner on every render profile's test split and on Motorcycle.

A refiner is judged on data it was not trained on (DESIGN, "Judging generalisation"): per
dataset, the validated MAE and density, the share of validated pixels off by more than 1 and
2 px, the sub-pixel gain over parabola interpolation, AUSE and the ECE of ``p_out``.

``split="validation"`` gives the matrix to choose settings and weights on: each profile's
validation scenes and the training mixture's (``randomised``), and no Motorcycle, which is a
test scene.
"""

from __future__ import annotations

from pathlib import Path

from kstereo.evaluation.datasets import motorcycle_pairs, rendered_pairs
from kstereo.evaluation.report import budget_table, write_report
from kstereo.evaluation.runner import evaluate_pairs
from kstereo.matching.discontinuities import FULL_SEARCH_REACH, MIN_PEAK_MARGIN
from kstereo.matching.discontinuities import discontinuity_margin as discontinuity_margin_for
from kstereo.matching.verification import MIN_FULL_SEARCH_MARGIN
from kstereo.models import BayesianRefiner

__all__ = ["DOMAIN_PROFILES", "domain_matrix", "domain_table"]

#: The evaluation profiles of the matrix (``randomised`` is the training distribution).
DOMAIN_PROFILES = ("active", "sparse", "ambient", "passive", "lowlight")
COLUMNS = {
    "mae_validated": "MAE validated [px]",
    "density": "density",
    "gross1_validated": "> 1 px",
    "gross2_validated": "> 2 px",
    "subpixel_gain": "sub-pixel gain",
    "ause": "AUSE",
    "ece": "ECE",
}


def domain_table(rows: dict[str, dict[str, dict]]) -> list[str]:
    """Markdown lines: one table per refiner, one row per dataset (``rows[dataset][refiner]``).

    Example:
        >>> row = dict.fromkeys(COLUMNS, 0.5)
        >>> domain_table({"active": {"refiner": row}})[2]
        '| active | 0.500 | 0.500 | 0.500 | 0.500 | 0.500 | 0.500 | 0.500 |'
    """

    def table(own: dict[str, dict]) -> list[str]:
        lines = ["| dataset | " + " | ".join(COLUMNS.values()) + " |", "|" + "---|" * (len(COLUMNS) + 1)]
        return lines + [f"| {d} | " + " | ".join(f"{row[k]:.3f}" for k in COLUMNS) + " |" for d, row in own.items()]

    return _per_refiner(rows, table)


def _budget_lines(budgets: dict[str, dict[str, dict]]) -> list[str]:
    """One error-budget table per refiner, a row per dataset (``budgets[dataset][refiner]``)."""
    return _per_refiner(budgets, lambda own: budget_table(own, "dataset"))


def _per_refiner(rows: dict[str, dict[str, dict]], table) -> list[str]:
    """``table(own)`` for each refiner's rows by dataset (``rows[dataset][refiner]``), titled with
    the refiner's name where there are several, each followed by a blank line."""
    refiners = list(dict.fromkeys(name for per in rows.values() for name in per))
    lines: list[str] = []
    for name in refiners:
        own = {dataset: per[name] for dataset, per in rows.items() if name in per}
        lines += ([f"**{name}**", ""] if len(refiners) > 1 else []) + table(own) + [""]
    return lines


def domain_matrix(
    refiners: dict[str, BayesianRefiner],
    output: str | Path,
    count: int = 10,
    height: int = 480,
    width: int = 640,
    max_disparity: int = 160,
    motorcycle_max_disparity: int = 80,
    profiles: tuple[str, ...] = DOMAIN_PROFILES,
    threshold: float = 0.05,
    progress: bool = True,
    discontinuity_margin: int | None = None,
    propagation: int = 0,
    min_peak_margin: float = MIN_PEAK_MARGIN,
    min_full_search_margin: float | None = MIN_FULL_SEARCH_MARGIN,
    full_search_reach: int = FULL_SEARCH_REACH,
    split: str = "test",
) -> Path:
    """Evaluate every refiner on ``count`` test scenes of each profile and on Motorcycle; with
    ``split="validation"``, on each profile's validation scenes and the training mixture's instead.

    Each dataset's full report goes to ``output/<dataset>/``; the matrix to
    ``output/domains.md`` and ``output/domains.json``. Returns the Markdown file's path.
    ``discontinuity_margin``, ``propagation``, ``min_peak_margin``, ``min_full_search_margin`` and
    ``full_search_reach`` go to :func:`~kstereo.evaluation.evaluate_pairs`.
    """
    import json

    output = Path(output)
    margin = discontinuity_margin_for(discontinuity_margin, 7)  # evaluate_pairs' default window
    rows: dict[str, dict[str, dict]] = {}
    budgets: dict[str, dict[str, dict]] = {}
    in_range: dict[str, dict[str, dict]] = {}
    beyond: dict[str, float] = {}
    if split not in ("test", "validation"):
        raise ValueError(f"split must be 'test' or 'validation', got {split!r}")
    if split == "test":
        datasets = [(p, rendered_pairs(count, height, width, p), max_disparity) for p in profiles]
        datasets.append(("motorcycle", motorcycle_pairs(), motorcycle_max_disparity))
    else:  # the training mixture's validation scenes too; Motorcycle is a test scene
        names = tuple(dict.fromkeys((*profiles, "randomised")))
        datasets = [(p, rendered_pairs(count, height, width, p, split), max_disparity) for p in names]
    for name, pairs, d_max in datasets:
        run = evaluate_pairs(
            pairs,
            refiners,
            d_max,
            threshold,
            progress=progress,
            discontinuity_margin=margin,
            propagation=propagation,
            min_peak_margin=min_peak_margin,
            min_full_search_margin=min_full_search_margin,
            full_search_reach=full_search_reach,
        )
        write_report(run, output / name, f"{name}: {count if name != 'motorcycle' else 1} {split} scene(s)")
        rows[name] = run.results["generalisation"]
        budgets[name] = run.results["error_budget"]
        in_range[name] = run.results["generalisation_in_range"]
        beyond[name] = run.results["beyond_range_share"]
    (output / "domains.json").write_text(json.dumps(rows, indent=2))
    (output / "domains_in_range.json").write_text(json.dumps({"beyond_range_share": beyond, **in_range}, indent=2))
    lines = [
        "# Domain matrix",
        "",
        f"Rendered profiles: {count} {split} scenes each at {width}x{height}, max disparity {max_disparity}"
        + (
            f"; Motorcycle: scikit-image's quarter-resolution Middlebury 2014 scene, max disparity "
            f"{motorcycle_max_disparity}, MAE at full resolution (x4)"
            if split == "test"
            else " (randomised: the training mixture)"
        )
        + ". Gross shares, the sub-pixel gain and the "
        "ECE (outlier := |error| > 1 px) at the input's resolution. Evaluable pixels: finite ground truth, "
        "not occluded (rendered), the whole search range inside the frame. Validated: p_out <= "
        f"{threshold}"
        + (f", more than {margin} px from a step of the raw disparity" if margin else "")
        + (f", coarsest-level peak margin >= {min_peak_margin}" if min_peak_margin else "")
        + (f", full-search margin >= {min_full_search_margin}" if min_full_search_margin is not None else "")
        + (f" within {full_search_reach} px" if full_search_reach else "")  # evaluate_pairs checked it
        + ".",
        "",
        *domain_table(rows),
        "## Ground truth within the search range",
        "",
        "The same, on the evaluable pixels whose ground truth lies in 0..max disparity (a surface nearer "
        "than the search range cannot be matched). Share of evaluable pixels beyond the range: "
        + ", ".join(f"{name} {share:.1%}" for name, share in beyond.items())
        + ".",
        "",
        *domain_table(in_range),
        "## Where the validated MAE comes from",
        "",
        "Each error bin's part of the validated MAE [px] (its share of the validated pixels), every evaluable "
        "pixel; bins at the input's resolution; MAE within 1 px: the MAE if every gross error were refused, "
        "the floor that no outlier screen can go below.",
        "",
        *_budget_lines(budgets),
    ]
    path = output / "domains.md"
    path.write_text("\n".join(lines).rstrip() + "\n")
    return path
