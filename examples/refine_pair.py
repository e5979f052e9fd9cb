"""Refine a pair: Motorcycle, match -> refine -> select
====================================================

The pipeline API on the Middlebury 2014 Motorcycle scene that ships with scikit-image (quarter
size, 80 disparities): :class:`~kstereo.inference.pipeline.StereoPipeline` matches the pair,
refines the disparity to sub-pixel accuracy with the shipped weights, predicts ``p_out`` (the
probability that a pixel is off by more than 1 px) and keeps the pixels it trusts: the
semi-dense map. The example scores that map against the ground truth, writes the pictures into
``--output`` and draws the four maps.

.. code-block:: bash

    python examples/refine_pair.py --output motorcycle_out
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from skimage import data

from kstereo import StereoPipeline
from kstereo.core.visualize import colorize, draw_result, save_png


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description="Refine a pair: Motorcycle, match -> refine -> select")
    parser.add_argument("--output", default="motorcycle_out")
    parser.add_argument(
        "--crop", type=int, default=0, help="use only the top-left crop of this height (for a quick run)"
    )
    args = parser.parse_args(argv)
    left, right, gt = data.stereo_motorcycle()
    to_tensor = lambda im: torch.from_numpy(im.astype(np.float32) / 255).permute(2, 0, 1)[None].mean(1, keepdim=True)  # noqa: E731
    left_t, right_t = to_tensor(left), to_tensor(right)
    gt_t = torch.from_numpy(gt.astype(np.float32))[None, None]
    if args.crop:
        left_t, right_t, gt_t = (t[..., : args.crop, :] for t in (left_t, right_t, gt_t))
    pipe = StereoPipeline.from_pretrained(max_disparity=80)
    out = pipe(left_t, right_t)
    known = torch.isfinite(gt_t)
    validated = out.validated & known
    mae = float((out.disparity - gt_t).abs()[validated].mean()) * 4  # quarter resolution -> full scale
    density = float(validated.sum() / known.sum())
    folder = Path(args.output)
    folder.mkdir(parents=True, exist_ok=True)
    hi = float(gt_t[known].max())
    save_png(folder / "disparity.png", colorize(out.disparity[0, 0], 0, hi))
    save_png(folder / "p_out.png", colorize(out.p_out[0, 0], 0, 1, cmap="viridis"))
    save_png(folder / "semidense.png", colorize(torch.where(out.validated, out.disparity, torch.inf)[0, 0], 0, hi))
    figure = draw(left_t, out, hi, f"Motorcycle: validated MAE {mae:.2f} px at {100 * density:.0f}% density")
    figure.savefig(folder / "figure.png", dpi=80)
    print(f"validated MAE {mae:.3f} px (full-resolution scale) at density {100 * density:.1f}%; pictures in {folder}")
    return {"mae_validated": mae, "density": density, "figure": figure}


def draw(left: torch.Tensor, result, vmax: float, title: str):
    """The left image, the refined disparity, ``p_out`` and the semi-dense map, side by side."""
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 4, figsize=(13, 3.2))
    draw_result(axes, left, result, vmax=vmax)
    figure.suptitle(title)
    figure.tight_layout()
    return figure


if __name__ == "__main__":
    main()
