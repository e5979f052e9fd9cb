"""The README's picture: what the shipped pipeline makes of Motorcycle.

    python docs/make_readme_figure.py      # writes docs/_static/motorcycle_result.png

scikit-image's Middlebury 2014 Motorcycle (quarter size, searched to 80 px) through
``StereoPipeline.from_pretrained``: the left image, the refined disparity, ``p_out`` and the
semi-dense map, drawn by :func:`kstereo.core.visualize.draw_result`. It prints the map's
validated MAE (full-resolution units) and its density among the pixels with ground truth.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

STATIC = Path(__file__).resolve().parent / "_static"


def motorcycle_figure(path: Path, dpi: int = 72) -> tuple[Path, float, float]:
    """Draw the figure into ``path``; returns it with the validated MAE [px] and density."""
    from matplotlib.figure import Figure
    from skimage import data

    from kstereo import StereoPipeline
    from kstereo.core.memory import reuse_freed_memory
    from kstereo.core.visualize import draw_result

    reuse_freed_memory()
    left, right, gt = data.stereo_motorcycle()
    grey = lambda im: torch.from_numpy(im.astype(np.float32) / 255).permute(2, 0, 1)[None].mean(1, keepdim=True)  # noqa: E731
    truth = torch.from_numpy(gt.astype(np.float32))[None, None]
    out = StereoPipeline.from_pretrained(max_disparity=80)(grey(left), grey(right))
    known = torch.isfinite(truth)
    validated = out.validated & known
    mae = 4 * float((out.disparity - truth).abs()[validated].mean())  # quarter size -> full-resolution px
    density = float(validated.sum() / known.sum())
    figure = Figure(figsize=(13, 3.1))
    axes = figure.subplots(1, 4)
    colour = torch.from_numpy(left.astype(np.float32) / 255).permute(2, 0, 1)
    draw_result(axes, colour, out, vmax=float(truth[known].max()))
    figure.suptitle("Motorcycle (Middlebury 2014, quarter size) through the shipped pipeline")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=dpi)
    return path, mae, density


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=STATIC / "motorcycle_result.png")
    parser.add_argument("--dpi", type=int, default=72)
    args = parser.parse_args(argv)
    path, mae, density = motorcycle_figure(args.output, args.dpi)
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB): MAE {mae:.3f} px, density {100 * density:.1f}%")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
