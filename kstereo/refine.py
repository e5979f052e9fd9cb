"""``python -m kstereo.refine LEFT RIGHT --max-disparity D --output DIR``: semi-dense disparity for a pair.

Writes ``disparity.pfm`` (refined, every pixel), ``p_out.pfm``, ``disparity_semidense.pfm``
(``+inf`` where p_out > threshold), ``raw_disparity.pfm`` and PNG pictures. Every file is
written to a temporary folder first and moved into DIR only when all succeeded, so an
error never leaves a half-written result that looks complete.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np


def _load_pair(left_path: str, right_path: str):
    import torch

    from kstereo.data.io import read_image

    left, right = read_image(left_path), read_image(right_path)
    if left.shape != right.shape:
        raise ValueError(f"{right_path}: size/channels {right.shape} differ from {left_path}'s {left.shape}")

    def to_tensor(image: np.ndarray) -> torch.Tensor:
        tensor = torch.from_numpy(image)
        return (tensor[None] if tensor.dim() == 2 else tensor.permute(2, 0, 1))[None].contiguous()

    return to_tensor(left), to_tensor(right)


def refine_pair(pipeline, left_path: str, right_path: str, output: Path) -> dict:
    """Run the pipeline on one pair of files and write the results into ``output``."""
    from kstereo.data.io import write_pfm
    from kstereo.visualize import colorize, save_png

    left, right = _load_pair(left_path, right_path)
    device = next(pipeline.refiner.parameters()).device
    result = pipeline(left.to(device), right.to(device))
    disp = result.disparity[0, 0].cpu().numpy()
    p_out = result.p_out[0, 0].cpu().numpy()
    raw = result.raw_disparity[0, 0].cpu().numpy()
    semi = np.where(result.validated[0, 0].cpu().numpy(), disp, np.inf)
    output.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".kstereo-", dir=output.parent))
    try:
        write_pfm(staging / "disparity.pfm", disp)
        write_pfm(staging / "p_out.pfm", p_out)
        write_pfm(staging / "disparity_semidense.pfm", semi)
        write_pfm(staging / "raw_disparity.pfm", raw)
        hi = float(np.nanmax(disp)) if np.isfinite(disp).any() else 1.0
        save_png(staging / "disparity.png", colorize(disp, 0, hi))
        save_png(staging / "p_out.png", colorize(p_out, 0, 1, cmap="viridis"))
        save_png(staging / "disparity_semidense.png", colorize(semi, 0, hi))
        if output.exists():
            shutil.rmtree(output)
        staging.replace(output)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return {"density": float(np.isfinite(semi).mean()), "output": str(output)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("left")
    parser.add_argument("right")
    parser.add_argument("--max-disparity", type=int, required=True)
    parser.add_argument("--output", required=True)
    parser.add_argument("--threshold", type=float, default=0.05)
    parser.add_argument("--checkpoint", default=None, help="weights or Lightning checkpoint (default: shipped weights)")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    if not 0.0 <= args.threshold <= 1.0:
        print(f"kstereo.refine: --threshold must be in [0, 1], got {args.threshold}", file=sys.stderr)
        return 2
    try:
        from kstereo.pipeline import StereoPipeline

        if args.checkpoint:
            pipeline = StereoPipeline.from_checkpoint(args.checkpoint, args.max_disparity, args.threshold, args.device)
        else:
            pipeline = StereoPipeline.from_pretrained(args.max_disparity, args.threshold, args.device)
        info = refine_pair(pipeline, args.left, args.right, Path(args.output))
    except (ValueError, TypeError, FileNotFoundError, PermissionError, OSError) as err:
        print(f"kstereo.refine: {err}", file=sys.stderr)
        return 2
    print(f"wrote {info['output']} (validated density {100 * info['density']:.1f}%)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
