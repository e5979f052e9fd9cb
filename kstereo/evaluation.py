"""Evaluation of the refiner against closed-form baselines: tables (Markdown, JSON) and figures."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
import torch

from kstereo.matching import HierarchicalZNCCMatcher
from kstereo.matching.subpixel import cost_interpolation, image_interpolation
from kstereo.metrics import ause, disparity_metrics, sparsification
from kstereo.models import BayesianRefiner

__all__ = ["evaluate_pairs", "middlebury_pairs", "motorcycle_pairs", "rendered_pairs", "write_report"]


def rendered_pairs(count: int, height: int = 480, width: int = 640, seed_offset: int = 2_000_000) -> Iterator[dict]:
    """Rendered test scenes from seeds never used in training (training: 0.., validation: 1e6..).

    Smaller frames scale the focal length and the disparity range with the width, so the
    scenes look the same at any size.
    """
    from kstereo.data.render import RenderConfig, render_scene

    base = RenderConfig()
    scale = width / base.width
    cfg = RenderConfig(
        height=height,
        width=width,
        focal=base.focal * scale,
        min_disparity=base.min_disparity * scale,
        max_disparity=base.max_disparity * scale,
    )
    for i in range(count):
        out = render_scene(seed_offset + i, cfg)
        yield {
            "name": f"rendered_{seed_offset + i}",
            "left": out["left"],
            "right": out["right"],
            "disparity": out["disparity"],
            "mask": None,
            "scale": 1.0,
        }


def motorcycle_pairs() -> Iterator[dict]:
    """scikit-image's Middlebury 2014 Motorcycle (quarter resolution, errors x4 to full scale)."""
    from kstereo.data.middlebury import motorcycle

    yield {**motorcycle(), "mask": None}


def middlebury_pairs(root: str, resolution: str = "Q") -> Iterator[dict]:
    """Middlebury 2014 scenes; the non-occluded mask is honoured, errors scaled to full resolution."""
    from kstereo.data.middlebury import MiddleburyDataset

    dataset = MiddleburyDataset(root, resolution)
    for i in range(len(dataset)):
        item = dataset[i]
        yield {**item, "mask": item.get("nonoccluded")}


def _right_disparity(matcher: HierarchicalZNCCMatcher, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """Right-view disparity by matching the mirrored pair (for left-right consistency)."""
    flipped = matcher(right.flip(-1), left.flip(-1))
    return flipped.disparity.flip(-1)


def opencv_sgbm(max_disparity: int):
    """OpenCV's semi-global matcher (3-way, 5x5 blocks, P1/P2 for 5x5), the classical peer of the
    evaluation and the benchmarks; ``None`` without OpenCV. ``compute`` gives 16x disparities.

    Example:
        >>> sgbm = opencv_sgbm(70)
        >>> sgbm is None or sgbm.getNumDisparities()  # rounded up to a multiple of 16
        80
    """
    try:
        import cv2
    except ImportError:
        return None
    ndisp = int(math.ceil((max_disparity + 1) / 16) * 16)
    return cv2.StereoSGBM_create(0, ndisp, 5, P1=8 * 25, P2=32 * 25, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)


def to_uint8(image: torch.Tensor) -> np.ndarray:
    """The first grey frame of a ``(B, 1, H, W)`` tensor in [0, 1] as an 8-bit array (OpenCV's input).

    Shape:
        - Input: :math:`(B, 1, H, W)`
        - Output: :math:`(H, W)` uint8

    Example:
        >>> to_uint8(torch.tensor([[[[0.0, 0.5, 1.0]]]])).tolist()
        [[0, 127, 255]]
    """
    return (image[0, 0].cpu().numpy() * 255).astype(np.uint8)


def evaluate_pairs(
    pairs: Iterable[dict],
    refiners: dict[str, BayesianRefiner],
    max_disparity: int,
    threshold: float = 0.05,
    window: int = 7,
    levels: int = 3,
    progress: bool = True,
) -> dict:
    """Run every method on every pair; metrics pooled over all pixels of the set.

    Args:
        pairs: dicts with ``left``, ``right`` (C, H, W) and ``disparity`` (1, H, W, inf where
            unknown); optional ``mask`` (pixels to score), ``scale`` (errors are multiplied
            by it, e.g. 4 for quarter-resolution Middlebury; default 1) and ``name``.
        refiners: trained refiners by the name they get in the tables.
        max_disparity, window, levels: matcher settings.
        threshold: p_out threshold of the validated pixels.
        progress: show a progress bar.

    Example:
        >>> from kstereo.data.render import RenderConfig, render_scene
        >>> tiny = RenderConfig(height=32, width=48, min_disparity=2, max_disparity=8, supersample=1)
        >>> pairs = [render_scene(seed, tiny) for seed in (1, 2)]
        >>> results = evaluate_pairs(pairs, {"refiner": BayesianRefiner().eval()}, 12, levels=2, progress=False)
        >>> sorted(results["methods"]["refiner"])[:4]
        ['bad0.5_all', 'bad0.5_validated', 'bad1_all', 'bad1_validated']
    """
    radius = next(iter(refiners.values())).radius if refiners else 3
    matcher = HierarchicalZNCCMatcher(max_disparity, window, levels, radius)
    sgbm = opencv_sgbm(max_disparity)
    pooled: dict[str, list[torch.Tensor]] = {}
    masks: dict[str, list[torch.Tensor]] = {}
    extras: dict[str, list[torch.Tensor]] = {"gt": [], "zncc_peak": [], "lr_check": []}
    maps = []
    if progress:
        from tqdm import tqdm

        pairs = tqdm(list(pairs), desc="evaluating", unit="pair")
    for index, pair in enumerate(pairs):
        missing = [k for k in ("left", "right", "disparity") if k not in pair]
        if missing:
            raise ValueError(f"pair {index} lacks {', '.join(missing)}")
        left, right = pair["left"][None], pair["right"][None]
        gt = pair["disparity"][None]
        known = torch.isfinite(gt) & (gt > 0)
        if pair.get("mask") is not None:
            known = known & pair["mask"][None].bool()
        gt = torch.where(known, gt, torch.full_like(gt, math.inf))
        match = matcher(left, right)
        preds = {"integer ZNCC": match.disparity}
        for method in ("parabola", "equiangular", "gaussian"):
            preds[f"cost interp. ({method})"] = cost_interpolation(
                match.disparity, match.cost_volume, match.support, method
            )
        preds["image interp."] = image_interpolation(left, right, match.disparity, window, max_disparity)
        if sgbm is not None:
            d = torch.from_numpy(sgbm.compute(to_uint8(left), to_uint8(right)).astype(np.float32) / 16.0)[None, None]
            preds["OpenCV SGBM"] = torch.where(d >= 0, d, torch.full_like(d, math.inf))
        p_outs = {}
        for name, refiner in refiners.items():
            out = refiner.predict(match.disparity, match.cost_volume, match.support)
            preds[name] = out.disparity
            p_outs[name] = out.p_out
        for name, pred in preds.items():
            pooled.setdefault(name, []).append(((pred - gt).abs() * pair.get("scale", 1.0)).flatten())
        for name, p in p_outs.items():
            masks.setdefault(name, []).append(p.flatten())
        right_d = _right_disparity(matcher, left, right)
        xs = torch.arange(left.shape[-1]).view(1, 1, 1, -1) - match.disparity.long()
        back = torch.gather(right_d, 3, xs.clamp(0, left.shape[-1] - 1))
        extras["gt"].append(gt.flatten())
        extras["zncc_peak"].append(-match.cost_volume[:, radius].flatten())
        extras["lr_check"].append(
            torch.where(xs >= 0, (back - match.disparity).abs(), torch.full_like(back, 1e3)).flatten()
        )
        if len(maps) < 2:
            maps.append(
                {
                    "name": pair.get("name", str(index)),
                    "left": left[0, 0],
                    "gt": gt[0, 0],
                    "preds": {k: v[0, 0] for k, v in preds.items()},
                    "p_out": {k: v[0, 0] for k, v in p_outs.items()},
                }
            )
    errors = {k: torch.cat(v) for k, v in pooled.items()}
    p_out = {k: torch.cat(v) for k, v in masks.items()}
    gt = torch.cat(extras["gt"])
    known = torch.isfinite(gt)
    results: dict = {"methods": {}, "on_refiner_validated": {}, "sparsification": {}, "threshold": threshold}
    zero = torch.zeros_like(gt)
    for name, err in errors.items():
        pred_err = torch.where(known, err, torch.full_like(err, math.inf))
        metrics = disparity_metrics(pred_err, zero, p_out.get(name), threshold, known & torch.isfinite(err))
        if name not in p_out:  # methods that invalidate pixels themselves (SGBM): their own density
            metrics["density"] = float((known & torch.isfinite(err)).sum() / known.sum().clamp_min(1))
        results["methods"][name] = metrics
    for ref_name, p in p_out.items():
        validated = known & (p <= threshold)
        results["on_refiner_validated"][ref_name] = {
            name: float(err[validated & torch.isfinite(err)].mean()) if validated.any() else float("nan")
            for name, err in errors.items()
        }
        err = errors[ref_name][known]
        curves = {
            "p_out": p[known],
            "ZNCC peak": torch.cat(extras["zncc_peak"])[known],
            "left-right check": torch.cat(extras["lr_check"])[known],
        }
        results["sparsification"][ref_name] = {
            k: {"ause": ause(err, u), "curve": sparsification(err, u).tolist()} for k, u in curves.items()
        }
        results["sparsification"][ref_name]["oracle"] = {"curve": sparsification(err, err).tolist()}
    results["_maps"] = maps
    return results


def write_report(results: dict, output: str | Path, title: str) -> Path:
    """Markdown + JSON tables and PNG figures (error maps, p_out, sparsification) in ``output``.

    Returns:
        The path of the Markdown report (``output/results.md``).

    Example:
        >>> import tempfile
        >>> from kstereo.data.render import RenderConfig, render_scene
        >>> tiny = RenderConfig(height=32, width=48, min_disparity=2, max_disparity=8, supersample=1)
        >>> results = evaluate_pairs([render_scene(1, tiny)], {"refiner": BayesianRefiner().eval()}, 12, levels=2,
        ...                          progress=False)
        >>> write_report(results, tempfile.mkdtemp(), "tiny").name
        'results.md'
    """
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    maps = results.pop("_maps", [])
    (output / "results.json").write_text(json.dumps(results, indent=2))
    lines = [
        f"# {title}",
        "",
        f"Validated pixels: p_out <= {results['threshold']}.",
        "",
        "| method | MAE validated [px] | density | MAE all [px] | bad-0.5 | bad-1 | bad-2 (all) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, m in results["methods"].items():
        lines.append(
            f"| {name} | {m['mae_validated']:.3f} | {m['density']:.3f} | {m['mae_all']:.3f} | "
            f"{m['bad0.5_all']:.3f} | {m['bad1_all']:.3f} | {m['bad2_all']:.3f} |"
        )
    for ref, row in results["on_refiner_validated"].items():
        lines += [
            "",
            f"MAE of every method on the pixels validated by **{ref}**:",
            "",
            "| method | MAE [px] |",
            "|---|---|",
        ]
        lines += [f"| {k} | {v:.3f} |" for k, v in row.items()]
    for ref, curves in results["sparsification"].items():
        lines += ["", f"AUSE of {ref} error (lower is better):", "", "| confidence | AUSE [px] |", "|---|---|"]
        lines += [f"| {k} | {v['ause']:.3f} |" for k, v in curves.items() if "ause" in v]
    path = output / "results.md"
    path.write_text("\n".join(lines) + "\n")
    _figures(results, maps, output)
    return path


def _file_name(name: str) -> str:
    """A method's name as a safe file-name part ("refiner w/o outlier branch" -> "refiner_wo_outlier_branch")."""
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name.replace("/", "")).strip("_")


def _figures(results: dict, maps: list[dict], output: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    for ref, curves in results["sparsification"].items():
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for name, c in curves.items():
            ax.plot(
                np.linspace(0, 95, len(c["curve"])), c["curve"], label=name, linestyle="--" if name == "oracle" else "-"
            )
        ax.set_xlabel("pixels removed [%]")
        ax.set_ylabel("MAE of the rest [px]")
        ax.set_title(f"sparsification: {ref}")
        ax.legend()
        fig.tight_layout()
        fig.savefig(output / f"sparsification_{_file_name(ref)}.png", dpi=110)
        plt.close(fig)
    for entry in maps:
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
        fig.savefig(output / f"maps_{_file_name(entry['name'])}.png", dpi=90)
        plt.close(fig)
