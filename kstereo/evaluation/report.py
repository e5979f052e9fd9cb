"""An :class:`~kstereo.evaluation.runner.Evaluation` as Markdown and JSON tables and PNG figures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from kstereo.evaluation.per_image import file_name, per_image_figures, per_image_lines, table5_lines
from kstereo.evaluation.runner import Evaluation

__all__ = ["budget_table", "file_name", "markdown_tables", "write_report"]


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *("| " + " | ".join(r) + " |" for r in rows)]


def _bin_name(low: float, high: float) -> str:
    return f"> {low:g} px" if high == float("inf") else f"{low:g}-{high:g} px"


def budget_table(budgets: dict[str, dict], label: str = "refiner") -> list[str]:
    """Markdown lines: a row per :func:`~kstereo.evaluation.metrics.error_budget`, each bin's part
    of the validated MAE with its share of the validated pixels, and the MAE within 1 px.

    Example:
        >>> budget = {"bins": [[0.0, 1.0, 0.9, 0.2], [1.0, float("inf"), 0.1, 0.5]], "mae": 0.7, "mae_within_1px": 0.22}
        >>> budget_table({"refiner": budget})[2]
        '| refiner | 0.700 | 0.200 (90.0%) | 0.500 (10.0%) | 0.220 |'
    """
    first = next(iter(budgets.values()), None)
    if first is None:
        return []
    header = [label, "MAE validated [px]", *(_bin_name(lo, hi) for lo, hi, *_ in first["bins"]), "MAE within 1 px"]
    rows = [
        [
            name,
            f"{b['mae']:.3f}",
            *(f"{part:.3f} ({share:.1%})" for *_, share, part in b["bins"]),
            f"{b['mae_within_1px']:.3f}",
        ]
        for name, b in budgets.items()
    ]
    return _table(header, rows)


def _selection_text(results: dict) -> str:
    """The validated map's rule, per refiner where their selections differ."""
    from dataclasses import fields

    from kstereo.inference.selection import Selection

    settings = results.get("selection")
    if not settings:
        return f"p_out <= {results['threshold']}"
    keys = [f.name for f in fields(Selection)]
    texts = {name: Selection(**{k: own[k] for k in keys}).describe(own["window"]) for name, own in settings.items()}
    if len(set(texts.values())) == 1:
        return next(iter(texts.values()))
    return "; ".join(f"{name}: {text}" for name, text in texts.items())


SGBM = "OpenCV SGBM"


def per_scene_lines(results: dict) -> list[str]:
    """Markdown: per refiner, a row of generalisation figures per scene (``per_scene``), with
    OpenCV SGBM's MAE and density on the scene's evaluable pixels beside them (its own
    validity check: the peer's semi-dense map). Nothing for a single scene.

    Example:
        >>> row = dict.fromkeys(("mae_validated", "density", "gross1_validated", "gross2_validated", "ece", "ause",
        ...                      "subpixel_gain"), 0.5)
        >>> sgbm = [{"name": "a", "mae_all": 1.0, "density": 0.8}, {"name": "b", "mae_all": 2.0, "density": 0.7}]
        >>> lines = per_scene_lines({"per_scene": {"a": {"r": row}, "b": {"r": row}},
        ...                          "per_image_methods": {"OpenCV SGBM": sgbm}})
        >>> lines[-1]
        '| b | 0.500 | 0.500 | 0.500 | 0.500 | 0.500 | 0.500 | 0.500 | 2.000 | 0.700 |'
    """
    scenes = results.get("per_scene") or {}
    if len(scenes) < 2:
        return []
    sgbm = {row["name"]: row for row in results.get("per_image_methods", {}).get(SGBM, [])}
    keys = ("mae_validated", "density", "gross1_validated", "gross2_validated", "ece", "ause", "subpixel_gain")
    header = ["scene", "MAE validated [px]", "density", "> 1 px", "> 2 px", "ECE", "AUSE", "sub-pixel gain"]
    header += ["SGBM MAE [px]", "SGBM density"]
    lines: list[str] = []
    refiners = list(dict.fromkeys(ref for per in scenes.values() for ref in per))
    for ref in refiners:
        rows = []
        for name, per in scenes.items():
            if ref in per:
                peer = sgbm.get(name, {})
                cells = [f"{per[ref][k]:.3f}" for k in keys]
                cells += [f"{peer.get('mae_all', float('nan')):.3f}", f"{peer.get('density', float('nan')):.3f}"]
                rows.append([name, *cells])
        lines += ["", f"Per scene, **{ref}** (generalisation figures of each scene alone; SGBM: its own map):", ""]
        lines += _table(header, rows)
    return lines


def markdown_tables(results: dict) -> list[str]:
    """The report's lines: pooled metrics, MAE on each refiner's validated pixels, the
    generalisation figures, AUSE, the per-scene comparison with the paper's Table 5 where
    ``results`` has one (``table5``, from :func:`~kstereo.evaluation.per_image.table5_rows`)
    and the per-image rows.

    Example:
        >>> row = {k: 0.5 for k in ("mae_validated", "density", "mae_all", "bad0.5_all", "bad1_all", "bad2_all")}
        >>> lines = markdown_tables({"threshold": 0.05, "methods": {"refiner": row}, "on_refiner_validated": {},
        ...                          "sparsification": {}})
        >>> lines[4]
        '| refiner | 0.500 | 0.500 | 0.500 | 0.500 | 0.500 | 0.500 |'
    """
    lines = [f"Validated pixels: {_selection_text(results)}.", ""]
    header = ["method", "MAE validated [px]", "density", "MAE all [px]", "bad-0.5", "bad-1", "bad-2 (all)"]
    keys = ("mae_validated", "density", "mae_all", "bad0.5_all", "bad1_all", "bad2_all")
    lines += _table(header, [[n] + [f"{m[k]:.3f}" for k in keys] for n, m in results["methods"].items()])
    for ref, row in results["on_refiner_validated"].items():
        lines += ["", f"MAE of every method on the pixels validated by **{ref}**:", ""]
        lines += _table(["method", "MAE [px]"], [[k, f"{v:.3f}"] for k, v in row.items()])
    gen = results.get("generalisation", {})
    if gen:
        lines += [
            "",
            "Generalisation (gross shares and calibration at the input's resolution; outlier := |error| > 1 px):",
            "",
        ]
        header = ["refiner", "MAE validated [px]", "density", "> 1 px", "> 2 px", "sub-pixel gain", "AUSE", "ECE"]
        keys = ("mae_validated", "density", "gross1_validated", "gross2_validated", "subpixel_gain", "ause", "ece")
        lines += _table(header, [[n] + [f"{g[k]:.3f}" for k in keys] for n, g in gen.items()])
        beyond, within = results.get("beyond_range_share", 0.0), results.get("generalisation_in_range", {})
        if beyond > 0 and within:  # surfaces nearer than the search range: the figures without them too
            lines += [
                "",
                f"The same without the {beyond:.1%} of pixels whose ground truth lies beyond the search range:",
                "",
            ]
            lines += _table(header, [[n] + [f"{g[k]:.3f}" for k in keys] for n, g in within.items()])
    lines += per_scene_lines(results)
    if results.get("error_budget"):
        lines += [
            "",
            "Error budget: each error bin's part of the validated MAE [px] (its share of the validated pixels); "
            "bins at the input's resolution; MAE within 1 px: the MAE if every gross error were refused:",
            "",
            *budget_table(results["error_budget"]),
        ]
    for ref, curves in results["sparsification"].items():
        lines += ["", f"AUSE of {ref} error (lower is better):", ""]
        lines += _table(
            ["confidence", "AUSE [px]"], [[k, f"{v['ause']:.3f}"] for k, v in curves.items() if "ause" in v]
        )
    if results.get("table5"):
        lines += ["", "## Per scene, beside the paper's Table 5", "", *table5_lines(results["table5"])]
    return lines + per_image_lines(results)


def write_report(evaluation: Evaluation, output: str | Path, title: str) -> Path:
    """Markdown + JSON tables and PNG figures (error maps, p_out, sparsification, reliability
    diagram, the paper's per-image Figs. 9 and 10: ``per_image_<refiner>.png`` and
    ``inlier_proportion_<refiner>.png``) in ``output``; the evaluation is left as it was.

    Returns:
        The path of the Markdown report (``output/results.md``).

    Example:
        >>> import tempfile
        >>> from kstereo.data.render import RenderConfig, render_scene
        >>> from kstereo.evaluation.runner import evaluate_pairs
        >>> from kstereo.inference import StereoPipeline
        >>> from kstereo.models import BayesianRefiner
        >>> tiny = RenderConfig(height=32, width=48, min_disparity=2, max_disparity=8, supersample=1)
        >>> pipe = StereoPipeline(BayesianRefiner(), 12, levels=2)
        >>> run = evaluate_pairs([render_scene(1, tiny)], {"refiner": pipe}, progress=False)
        >>> write_report(run, tempfile.mkdtemp(), "tiny").name
        'results.md'
    """
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    results = evaluation.results
    (output / "results.json").write_text(json.dumps(results, indent=2))
    path = output / "results.md"
    path.write_text("\n".join([f"# {title}", "", *markdown_tables(results)]) + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
    except ImportError:
        return path
    _sparsification_figures(results, output)
    _reliability_figures(results, output)
    _budget_figure(results, output)
    per_image_figures(results, output)
    for entry in evaluation.maps:
        _maps_figure(entry, output)
    return path


def _sparsification_figures(results: dict, output: Path) -> None:
    import matplotlib.pyplot as plt

    for ref, curves in results["sparsification"].items():
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for name, c in curves.items():
            x = np.linspace(0, 95, len(c["curve"]))
            ax.plot(x, c["curve"], label=name, linestyle="--" if name == "oracle" else "-")
        ax.set(xlabel="pixels removed [%]", ylabel="MAE of the rest [px]", title=f"sparsification: {ref}")
        ax.legend()
        fig.tight_layout()
        fig.savefig(output / f"sparsification_{file_name(ref)}.png", dpi=110)
        plt.close(fig)


def _reliability_figures(results: dict, output: Path) -> None:
    """Reliability diagram: observed outlier rate per p_out bin against the diagonal."""
    import matplotlib.pyplot as plt

    for ref, cal in results.get("calibration", {}).items():
        bins = np.array(cal["bins"], dtype=float)
        filled = bins[:, 2] > 0
        centres = (np.arange(len(bins)) + 0.5) / len(bins)
        fig, (ax, hist) = plt.subplots(2, 1, figsize=(4.5, 5), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
        ax.plot([0, 1], [0, 1], "k--", lw=1, label="calibrated")
        ax.bar(centres[filled], bins[filled, 1], width=1 / len(bins), alpha=0.6, edgecolor="k", label="observed")
        ax.plot(bins[filled, 0], bins[filled, 1], "o-", color="C3", label="mean p_out vs rate")
        ax.set(ylabel="outlier rate (|error| > 1 px)", title=f"reliability: {ref} (ECE {cal['ece']:.3f})")
        ax.legend(fontsize=8)
        hist.bar(centres, bins[:, 2] / max(bins[:, 2].sum(), 1), width=1 / len(bins), color="C0")
        hist.set(xlabel="p_out", ylabel="pixels")
        fig.tight_layout()
        fig.savefig(output / f"reliability_{file_name(ref)}.png", dpi=110)
        plt.close(fig)


def _budget_figure(results: dict, output: Path) -> None:
    """Error budget: one stacked bar per refiner, each error bin's part of the validated MAE,
    beside the MAE within 1 px (``error_budget.png``)."""
    import matplotlib.pyplot as plt

    budgets = {k: v for k, v in results.get("error_budget", {}).items() if np.isfinite(v["mae"])}
    if not budgets:
        return
    fig, ax = plt.subplots(figsize=(7, 0.9 + 0.6 * len(budgets)))
    names = list(budgets)
    for row, name in enumerate(names):
        left = 0.0
        for i, (low, high, _share, part) in enumerate(budgets[name]["bins"]):
            label = _bin_name(low, high) if row == 0 else None
            ax.barh(row, part, left=left, color=plt.cm.viridis(i / max(len(budgets[name]["bins"]) - 1, 1)), label=label)
            left += part
        ax.plot([budgets[name]["mae_within_1px"]] * 2, [row - 0.4, row + 0.4], "r-", lw=2,
                label="MAE within 1 px" if row == 0 else None)  # fmt: skip
    ax.set_yticks(range(len(names)), [n if len(n) < 40 else n[:37] + "..." for n in names])
    ax.invert_yaxis()
    ax.set(xlabel="part of the validated MAE [px]", title="where the validated MAE comes from (error bins)")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    fig.savefig(output / "error_budget.png", dpi=110, bbox_inches="tight")
    plt.close(fig)


def _maps_figure(entry: dict, output: Path) -> None:
    import matplotlib.pyplot as plt

    names = [n for n in entry["preds"] if n in ("integer ZNCC", "cost interp. (parabola)") or n in entry["p_out"]]
    fig, axes = plt.subplots(2, len(names) + 1, figsize=(3.2 * (len(names) + 1), 5))
    gt = entry["gt"]
    axes[0, 0].imshow(entry["left"], cmap="gray")
    axes[0, 0].set_title("left")
    axes[1, 0].imshow(torch.where(torch.isfinite(gt), gt, torch.nan), cmap="turbo")
    axes[1, 0].set_title("ground truth")
    for j, name in enumerate(names, 1):
        err = (entry["preds"][name] - gt).abs()
        axes[0, j].imshow(torch.where(torch.isfinite(err), err, torch.nan), cmap="magma", vmin=0, vmax=1)
        axes[0, j].set_title(f"|error| {name}", fontsize=8)
        if name in entry["p_out"]:
            axes[1, j].imshow(entry["p_out"][name], cmap="viridis", vmin=0, vmax=1)
            axes[1, j].set_title(f"p_out {name}", fontsize=8)
    for ax in axes.flat:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(output / f"maps_{file_name(entry['name'])}.png", dpi=90)
    plt.close(fig)
