"""Per-image results: the rows of ``results.json``'s per-image sections, their Markdown, the
paper's Table 5 beside Middlebury scenes, and the paper's per-image figures.

The paper's Fig. 9 shows each test image's MAE on the validated pixels (the refiner with and
without the outlier branch and the raw integer disparity on the same pixels) and on the whole
image; its Fig. 10 the histogram of each image's inlier proportion.
"""

from __future__ import annotations

import math
import re
import statistics
from pathlib import Path

import torch

__all__ = [
    "SCENES",
    "TABLE5",
    "file_name",
    "image_row",
    "method_row",
    "per_image_figures",
    "per_image_lines",
    "scene_key",
    "table5_lines",
    "table5_rows",
]

#: The scenes of the paper's Table 5 (Middlebury 2014 training scenes).
SCENES = (
    "Adirondack",
    "Jadeplant",
    "Motorcycle",
    "Piano",
    "Pipes",
    "Playroom",
    "Playtable",
    "Recycle",
    "Shelves",
    "Vintage",
)
#: The paper's Table 5, MAE [px] on each method's own validated pixels at full-resolution
#: scale: its own row and that of DCNN, the table's first and strongest other method.
TABLE5 = {
    "paper (ours)": dict(zip(SCENES, (0.21, 0.22, 0.66, 0.46, 0.22, 0.48, 0.33, 0.44, 0.45, 0.72), strict=True)),
    "DCNN": dict(zip(SCENES, (0.33, 0.31, 0.33, 0.40, 0.30, 0.49, 0.25, 0.37, 0.43, 0.39), strict=True)),
}
TABLE_ROWS = 50  # images listed in the Markdown per refiner (all of them are in results.json)


def _mean(values: torch.Tensor) -> float:
    return float(values.mean()) if values.numel() else float("nan")


def image_row(
    name: str,
    errors: dict[str, torch.Tensor],
    refiner: str,
    p_out: torch.Tensor,
    known: torch.Tensor,
    scale: float,
    threshold: float,
) -> dict:
    """One image's figures for one refiner: its validated MAE (``x scale``) and density, the
    share of its validated pixels off by more than 1 px (input resolution), its inlier
    proportion (share of *all* the image's pixels with ``p_out <= threshold``), its MAE on
    every evaluable pixel and every method's MAE on its validated pixels (``on_validated``).
    ``p_out`` is the screened one (:meth:`~kstereo.inference.selection.Selection.screen`:
    ``inf`` where a screen refuses the pixel), so validated means the pipeline's map.

    Example:
        >>> err = {"refiner": torch.tensor([0.1, 0.3, 2.0]), "raw": torch.tensor([0.4, 0.2, 3.0])}
        >>> row = image_row("a", err, "refiner", torch.tensor([0.0, 0.0, 0.9]), torch.ones(3, dtype=torch.bool),
        ...                 1.0, 0.05)
        >>> round(row["mae_validated"], 2), round(row["inlier_proportion"], 3), round(row["on_validated"]["raw"], 2)
        (0.2, 0.667, 0.3)
    """
    error = errors[refiner]
    validated = known & (p_out <= threshold)
    n_known, n_val = int(known.sum()), int(validated.sum())
    return {
        "name": name,
        "mae_validated": _mean(error[validated]) * scale,
        "density": n_val / max(n_known, 1),
        "gross1_validated": _mean((error[validated] > 1).float()),
        "inlier_proportion": float((p_out <= threshold).float().mean()),
        "pixels": n_known,
        "validated_pixels": n_val,
        "mae_all": _mean(error[known]) * scale,
        "on_validated": {k: _mean(e[validated & torch.isfinite(e)]) * scale for k, e in errors.items()},
    }


def method_row(name: str, error: torch.Tensor, known: torch.Tensor, scale: float) -> dict:
    """One image's MAE (``x scale``) of one method on the evaluable pixels it gives a value for,
    and the share of those (``density``: below 1 for methods that invalidate, like SGBM).

    Example:
        >>> row = method_row("a", torch.tensor([0.5, float("inf"), 1.5]), torch.ones(3, dtype=torch.bool), 2.0)
        >>> row["mae_all"], round(row["density"], 3)
        (2.0, 0.667)
    """
    scored = known & torch.isfinite(error)
    return {
        "name": name,
        "mae_all": _mean(error[scored]) * scale,
        "density": int(scored.sum()) / max(int(known.sum()), 1),
    }


def _summary(rows: list[dict], key: str) -> str:
    values = sorted(r[key] for r in rows if not math.isnan(r[key]))
    if not values:
        return "n/a"
    mean, median = sum(values) / len(values), statistics.median(values)
    return f"mean {mean:.3f}, median {median:.3f}, {values[0]:.3f} to {values[-1]:.3f}"


def per_image_lines(results: dict) -> list[str]:
    """Markdown: per refiner, the spread of its per-image figures and a row per image (the first
    :data:`TABLE_ROWS`).

    Example:
        >>> row = {"name": "a", "mae_validated": 0.2, "density": 0.5, "inlier_proportion": 0.4, "mae_all": 0.9,
        ...        "on_validated": {"integer ZNCC": 0.3}}
        >>> per_image_lines({"per_image": {"refiner": [row]}})[-1]
        '| a | 0.400 | 0.500 | 0.200 | 0.300 | 0.900 |'
    """
    lines: list[str] = []
    for ref, rows in results.get("per_image", {}).items():
        if not rows:
            continue
        lines += [
            "",
            f"Per image, **{ref}** ({len(rows)} images): inlier proportion {_summary(rows, 'inlier_proportion')}; "
            f"validated MAE {_summary(rows, 'mae_validated')} px.",
            "",
            "| image | inlier proportion | density | MAE validated [px] | integer ZNCC on them [px] | MAE all [px] |",
            "|---|---|---|---|---|---|",
        ]
        for r in rows[:TABLE_ROWS]:
            raw = r.get("on_validated", {}).get("integer ZNCC", float("nan"))
            values = (r["inlier_proportion"], r["density"], r["mae_validated"], raw, r.get("mae_all", float("nan")))
            lines.append(f"| {r['name']} | " + " | ".join(f"{v:.3f}" for v in values) + " |")
        if len(rows) > TABLE_ROWS:
            lines.append(f"\n({TABLE_ROWS} of {len(rows)} images listed; all in results.json.)")
    return lines


def scene_key(name: str) -> str:
    """The Table 5 name of a Middlebury scene folder: ``Adirondack-perfect`` and ``Motorcycle_Q``
    are ``Adirondack`` and ``Motorcycle``; ``MotorcycleE`` stays itself.

    Example:
        >>> scene_key("Adirondack-perfect"), scene_key("Motorcycle_Q"), scene_key("MotorcycleE")
        ('Adirondack', 'Motorcycle', 'MotorcycleE')
    """
    return re.split(r"[-_]", name, maxsplit=1)[0]


def table5_rows(results: dict) -> dict[str, dict]:
    """Per scene: every refiner's validated MAE and density (``ours``) beside the paper's Table 5
    rows (``None`` for scenes not in it).

    Example:
        >>> rows = table5_rows({"per_image": {"refiner": [{"name": "Piano", "mae_validated": 0.5, "density": 0.6}]}})
        >>> rows["Piano"]["paper (ours)"], rows["Piano"]["DCNN"], rows["Piano"]["ours"]["refiner"]["mae_validated"]
        (0.46, 0.4, 0.5)
    """
    rows: dict[str, dict] = {}
    for ref, images in results.get("per_image", {}).items():
        for image in images:
            key = scene_key(image["name"])
            row = rows.setdefault(image["name"], {k: table.get(key) for k, table in TABLE5.items()})
            row.setdefault("ours", {})[ref] = {k: image[k] for k in ("mae_validated", "density")}
    return rows


def _cell(value: float | None) -> str:
    return "-" if value is None or math.isnan(value) else f"{value:.2f}"


def table5_lines(rows: dict[str, dict]) -> list[str]:
    """Markdown: one row per scene, each refiner's validated MAE [px] (density) beside the
    paper's Table 5 rows; the last row averages the scenes Table 5 lists.

    Example:
        >>> rows = {"Piano": {"paper (ours)": 0.46, "DCNN": 0.4, "ours": {"r": {"mae_validated": 0.5, "density": 0.6}}}}
        >>> table5_lines(rows)[4]
        '| Piano | 0.50 (60%) | 0.46 | 0.40 |'
    """
    refiners = list(dict.fromkeys(ref for row in rows.values() for ref in row["ours"]))
    header = ["scene", *(f"{ref} MAE (density)" for ref in refiners), *TABLE5]
    lines = [
        "MAE [px] on validated pixels, at full-resolution scale; the paper's Table 5 rows for comparison.",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for scene, row in rows.items():
        ours = [row["ours"].get(ref) for ref in refiners]
        cells = [f"{_cell(o['mae_validated'])} ({o['density']:.0%})" if o else "-" for o in ours]
        lines.append(f"| {scene} | " + " | ".join(cells + [_cell(row[k]) for k in TABLE5]) + " |")
    listed = [row for row in rows.values() if row["paper (ours)"] is not None]
    if listed:
        means = [
            _mean(torch.tensor([r["ours"][ref]["mae_validated"] for r in listed if ref in r["ours"]]))
            for ref in refiners
        ]
        paper = [_mean(torch.tensor([r[k] for r in listed])) for k in TABLE5]
        lines.append(f"| mean of {len(listed)} Table 5 scene(s) | " + " | ".join(map(_cell, means + paper)) + " |")
    return lines


def file_name(name: str) -> str:
    """A method's name as a safe file-name part.

    Example:
        >>> file_name("refiner w/o outlier branch")
        'refiner_wo_outlier_branch'
    """
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name.replace("/", "")).strip("_")


def per_image_figures(results: dict, output: Path) -> None:
    """``per_image_<refiner>.png`` (the paper's Fig. 9) and ``inlier_proportion_<refiner>.png``
    (its Fig. 10) for every refiner of ``results["per_image"]``; matplotlib must be importable."""
    for ref, rows in results.get("per_image", {}).items():
        if rows:
            _mae_figure(ref, rows, results.get("per_image_methods", {}), output / f"per_image_{file_name(ref)}.png")
            _inlier_figure(ref, rows, output / f"inlier_proportion_{file_name(ref)}.png")


def _figure_methods(ref: str, rows: list[dict]) -> list[str]:
    """The refiner, the other refiners, then the raw integer disparity and the parabola."""
    known = rows[0].get("on_validated", {})
    refiners = [ref, *(k for k in known if k != ref and not k.startswith(("integer", "cost", "image", "OpenCV")))]
    return refiners + [k for k in ("integer ZNCC", "cost interp. (parabola)") if k in known]


def _bars(ax, values: dict[str, list[float]], names: list[str], ylabel: str, title: str) -> None:
    import numpy as np

    x = np.arange(len(names))
    width = 0.8 / max(len(values), 1)
    for j, (method, ys) in enumerate(values.items()):
        ax.bar(x + (j - (len(values) - 1) / 2) * width, ys, width, label=method)
    ax.set_yscale("log")
    ax.set(ylabel=ylabel, title=title)
    ax.set_xticks(x, names if len(names) <= 20 else [""] * len(names), rotation=60, ha="right", fontsize=7)


def _mae_figure(ref: str, rows: list[dict], methods: dict, path: Path) -> None:
    import matplotlib.pyplot as plt

    names, chosen = [r["name"] for r in rows], _figure_methods(ref, rows)
    nan = float("nan")
    on_val = {m: [r.get("on_validated", {}).get(m, nan) for r in rows] for m in chosen}
    on_all = {m: [r["mae_all"] for r in methods[m]] for m in chosen if len(methods.get(m, ())) == len(rows)}
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(max(6.0, 0.35 * len(rows) * len(chosen) / 2), 7), sharex=True)
    _bars(top, on_val, names, "MAE [px]", f"on the pixels {ref} validates (its selection)")
    _bars(bottom, on_all, names, "MAE [px]", "on every evaluable pixel")
    top.legend(fontsize=7)
    fig.suptitle(f"per-image MAE: {ref}", fontsize=10)
    bottom.set_xlabel("image")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _inlier_figure(ref: str, rows: list[dict], path: Path) -> None:
    import matplotlib.pyplot as plt

    shares = [r["inlier_proportion"] for r in rows]
    mean = sum(shares) / len(shares)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.hist(shares, bins=20, range=(0, 1), color="C0", edgecolor="k")
    ax.axvline(mean, color="C3", linestyle="--", label=f"mean {mean:.0%}")
    ax.set(xlabel="inlier proportion (share of pixels with p_out <= threshold)", ylabel="images")
    ax.yaxis.get_major_locator().set_params(integer=True)
    ax.set_title(f"{ref}: {len(rows)} images", fontsize=10)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
