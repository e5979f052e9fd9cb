"""``python -m kstereo.refine LEFT RIGHT --max-disparity D --output DIR``: semi-dense disparity for a pair.

Writes ``disparity.pfm`` (refined, every pixel), ``p_out.pfm``, ``disparity_semidense.pfm``
(``+inf`` where the pipeline's selection does not validate the pixel), ``raw_disparity.pfm`` and PNG pictures; with
``--calib`` also ``points.ply``, the validated pixels in 3D. Every file is written to a
temporary folder first and moved into place only when all succeeded, so an error never
leaves a half-written result that looks complete.

Many pairs: give two folders (files of the same name are a pair) or ``--pairs LIST`` (a
text file, one ``LEFT RIGHT [NAME]`` per line, paths relative to the list); each pair's
results go to ``DIR/NAME``. A pair that fails is reported in one line and the others go
on; the exit code is then 2.

RealSense cameras: ``--realsense [SERIAL]`` or ``--recording FILE`` (see :mod:`kstereo.sources.cli`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from kstereo.core.memory import reuse_freed_memory
from kstereo.core.screen_arguments import add_screen_arguments
from kstereo.sources.cli import add_camera_arguments, dispatch


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m kstereo.refine",
        description="Semi-dense disparity (and optionally a point cloud) of rectified pairs.",
    )
    parser.add_argument("left", nargs="?", help="left image, or a folder of left images")
    parser.add_argument("right", nargs="?", help="right image, or a folder of right images")
    parser.add_argument("--pairs", default=None, help="text file of 'LEFT RIGHT [NAME]' lines")
    parser.add_argument("--max-disparity", type=int, default=None, help="matcher range in px (below the width)")
    parser.add_argument("--output", required=True, help="result folder (one sub-folder per pair in batch mode)")
    parser.add_argument("--threshold", type=float, default=0.05, help="validated where p_out <= this (0.05)")
    parser.add_argument("--checkpoint", default=None, help="weights or Lightning checkpoint (default: shipped weights)")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    parser.add_argument("--tile", type=int, default=None, help="refine in tiles of this size (bounded memory)")
    parser.add_argument(
        "--propagation", type=int, default=0, help="rounds of hypothesis propagation after matching (slow; 0: none)"
    )
    parser.add_argument("--grey", action="store_true", help="match colour pairs as grey images")
    add_screen_arguments(parser)  # --discontinuity-margin, --min-peak-margin, --min-full-search-margin, ...
    parser.add_argument(
        "--calib", default=None, help="'focal,baseline,cx,cy[,doffs]' or a Middlebury calib.txt: also write points.ply"
    )
    add_camera_arguments(parser)  # --realsense, --recording, --min-depth, --frames, --view, ...
    return parser


def _pairs(args) -> tuple[list[tuple[Path, Path, str]] | None, str | None]:
    """(pairs, None) for batch mode, (None, None) for one pair, or (None, error)."""
    from kstereo.inference.pairs import folder_pairs, list_pairs

    if args.pairs is not None:
        if args.left or args.right:
            return None, "give either LEFT RIGHT or --pairs, not both"
        return list_pairs(Path(args.pairs)), None
    if not (args.left and args.right):
        return None, "give LEFT and RIGHT (images or folders) or --pairs LIST"
    left, right = Path(args.left), Path(args.right)
    if left.is_dir() != right.is_dir() and left.exists() and right.exists():
        return None, f"LEFT and RIGHT must both be images or both folders: {left}, {right}"
    return (folder_pairs(left, right), None) if left.is_dir() else (None, None)


def _run_batch(pipeline, pairs, output: Path, calibration) -> int:
    from tqdm import tqdm

    from kstereo.inference.outputs import refine_pairs

    failed = 0
    densities = []
    # the next pair is read and matched while this one is refined (StereoPipeline.stream)
    bar = tqdm(refine_pairs(pipeline, pairs, output, calibration), total=len(pairs), desc="refining", unit="pair")
    for name, info in bar:
        if isinstance(info, BaseException):
            failed += 1
            bar.write(f"kstereo.refine: {name}: {info}", file=sys.stderr)
        else:
            densities.append(info["density"])
    mean = f", mean validated density {100 * np.mean(densities):.1f}%" if densities else ""
    print(f"wrote {len(pairs) - failed} of {len(pairs)} pairs into {output}{mean}")
    if failed:
        print(f"kstereo.refine: {failed} of {len(pairs)} pairs failed (see above)", file=sys.stderr)
    return 2 if failed else 0


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    reuse_freed_memory()  # frame after frame: reuse the buffers a frame frees (kstereo.core.memory)
    camera = dispatch(args, parser)  # the camera mode's exit code, or None for files
    if camera is not None:
        return camera

    def fail(message: str) -> int:
        print(f"kstereo.refine: {message}", file=sys.stderr)
        return 2

    try:
        import torch

        from kstereo.core.checks import check_probability
        from kstereo.inference.geometry import StereoCalibration
        from kstereo.inference.outputs import refine_pair
        from kstereo.inference.pipeline import pipeline_from_args

        check_probability(args.threshold, "--threshold")

        if args.device.startswith("cuda") and not torch.cuda.is_available():
            return fail(f"--device {args.device}: no CUDA device is available")
        pairs, error = _pairs(args)
        if error:
            return fail(error)
        calibration = StereoCalibration.parse(args.calib) if args.calib else None
        pipeline = pipeline_from_args(args, args.max_disparity)
        if pairs is not None:
            return _run_batch(pipeline, pairs, Path(args.output), calibration)
        info = refine_pair(pipeline, args.left, args.right, Path(args.output), calibration)
    except (ValueError, TypeError, OSError) as err:
        return fail(str(err))
    points = f", {info['points']} points in points.ply" if "points" in info else ""
    print(f"wrote {info['output']} (validated density {100 * info['density']:.1f}%{points})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
