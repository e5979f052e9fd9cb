"""``python -m kstereo.refine LEFT RIGHT --max-disparity D --output DIR``: semi-dense disparity for a pair.

Writes ``disparity.pfm`` (refined, every pixel), ``p_out.pfm``, ``disparity_semidense.pfm``
(``+inf`` where the pipeline's selection does not validate the pixel), ``raw_disparity.pfm`` and PNG pictures; with
``--calib`` also ``points.ply``, the validated pixels in 3D. Every file is written to a
temporary folder first and moved into place only when all succeeded, so an error never
leaves a half-written result that looks complete.

Many pairs: give two folders (files of the same name are a pair) or ``--pairs LIST`` (a
text file, one ``LEFT RIGHT [NAME]`` per line, paths relative to the list); each pair's
results go to ``DIR/NAME``. This batch mode runs through Lightning's ``Trainer.predict``
(:func:`kstereo.inference.batch.refine_dataset`): ``--devices N`` processes (CPU) or GPUs per
node, ``--num-nodes M``, ``--accelerator cpu|gpu|auto`` and ``--strategy`` (``ddp`` when
N x M > 1: on a CPU, N gloo processes that share the cores, ``--threads T`` numba and torch
threads each, 1 by default, so that the files do not depend on N). Each pair is refined
once; a re-run skips the pairs whose folder is complete and says how many, so a killed run
run again completes the set. ``DIR/summary.jsonl`` has one line per complete pair (density,
seconds, rank); a pair that fails is reported in one line and in ``DIR/failures.txt``, the
others go on, and the exit code is then 2.

RealSense cameras: ``--realsense [SERIAL]`` or ``--recording FILE`` (see :mod:`kstereo.sources.cli`).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path

from kstereo.core.memory import reuse_freed_memory
from kstereo.core.screen_arguments import add_screen_arguments
from kstereo.sources.cli import add_camera_arguments, camera_mode, dispatch

_DISTRIBUTED = ("devices", "num_nodes", "accelerator", "strategy", "threads")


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
    parser.add_argument(
        "--refine-everywhere",
        action="store_true",
        help="refine every pixel, so that p_out holds the network's estimate where a screen refuses the pixel "
        "too (slower); default: the pixels no screen refuses alone, p_out 1 and the raw disparity elsewhere",
    )
    add_screen_arguments(parser)  # --discontinuity-margin, --min-peak-margin, --min-full-search-margin, ...
    parser.add_argument(
        "--calib", default=None, help="'focal,baseline,cx,cy[,doffs]' or a Middlebury calib.txt: also write points.ply"
    )
    batch = parser.add_argument_group("batch mode on many processes, GPUs and nodes (Lightning's Trainer.predict)")
    batch.add_argument("--devices", default=None, metavar="N", help="processes (CPU) or GPUs per node, or 'auto' (1)")
    batch.add_argument("--num-nodes", type=int, default=None, metavar="M", help="machines (1)")
    batch.add_argument(
        "--accelerator", default=None, choices=("cpu", "gpu", "auto"), help="default: gpu for --device cuda, else cpu"
    )
    batch.add_argument("--strategy", default=None, help="a Lightning strategy (default: ddp when N x M > 1)")
    batch.add_argument(
        "--threads", type=int, default=None, metavar="T",
        help="matcher (numba) and torch threads per process (1; the same T gives the same files for any N)",
    )  # fmt: skip
    add_camera_arguments(parser)  # --realsense, --recording, --min-depth, --frames, --view, ...
    return parser


def _devices(text: str | None, device: str) -> int | str | list[int]:
    """``--devices`` as Lightning takes it: a count, ``"auto"`` or GPU indices (``0,1``)."""
    if text is None:
        index = re.fullmatch(r"cuda:(\d+)", device)
        return [int(index[1])] if index else 1
    text = text.strip()
    if text == "auto":
        return text
    if re.fullmatch(r"\d+", text) and int(text) >= 1:
        return int(text)
    if re.fullmatch(r"(\d+,)+\d*", text):  # GPU indices: "0,1", or "1," for GPU 1 alone
        return [int(i) for i in text.split(",") if i]
    raise ValueError(f"--devices must be a whole number >= 1, 'auto' or GPU indices such as 0,1; got {text!r}")


def _distributed_flags(args) -> list[str]:
    return [f"--{name.replace('_', '-')}" for name in _DISTRIBUTED if getattr(args, name) is not None]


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


def _run_batch(args, pairs, output: Path, calibration) -> int:
    """Batch mode through Lightning's predict; every process of the run comes here."""
    from kstereo.inference.batch import FAILURES, refine_dataset
    from kstereo.inference.pipeline import pipeline_from_args

    devices = _devices(args.devices, args.device)
    num_nodes = 1 if args.num_nodes is None else args.num_nodes
    if num_nodes < 1:
        raise ValueError(f"--num-nodes must be at least 1, got {num_nodes}")
    threads = 1 if args.threads is None else args.threads
    if threads < 1:
        raise ValueError(f"--threads must be at least 1, got {threads}")
    accelerator = args.accelerator or ("gpu" if args.device.startswith("cuda") else "cpu")
    # each process builds its pipeline on the CPU; the Trainer moves it to the process's device
    pipeline = pipeline_from_args(argparse.Namespace(**{**vars(args), "device": "cpu"}), args.max_disparity)
    report = refine_dataset(
        pairs, output, pipeline, calibration, accelerator=accelerator, devices=devices, num_nodes=num_nodes,
        strategy=args.strategy, prefix="kstereo.refine: ", threads=threads,
    )  # fmt: skip
    if report is None:  # another process of the run (rank 0 reports), or ddp_spawn's launcher
        return 2 if (output / FAILURES).is_file() and _is_launcher() else 0
    _print_batch_written(output)
    return 2 if report.failed else 0


def _is_launcher() -> bool:
    return "LOCAL_RANK" not in os.environ and "RANK" not in os.environ


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    reuse_freed_memory()  # frame after frame: reuse the buffers a frame frees (kstereo.core.memory)
    if camera_mode(args) and _distributed_flags(args):
        print(
            f"kstereo.refine: {', '.join(_distributed_flags(args))}: for folders and --pairs lists; "
            "a camera or a recording is refined frame by frame in one process",
            file=sys.stderr,
        )
        return 2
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
        if pairs is not None:
            return _run_batch(args, pairs, Path(args.output), calibration)
        if _distributed_flags(args):
            return fail(f"{', '.join(_distributed_flags(args))}: only in batch mode (two folders or --pairs LIST)")
        pipeline = pipeline_from_args(args, args.max_disparity)
        info = refine_pair(pipeline, args.left, args.right, Path(args.output), calibration)
    except (ValueError, TypeError, OSError) as err:
        return fail(str(err))
    _print_pair_written(info)
    return 0


def _print_pair_written(info: dict) -> None:
    """The closing lines of one refined pair: its files, the validated density and the point count."""
    from kstereo.core.report_lines import print_written

    folder = Path(info["output"])
    files = {
        "refined disparity": ["disparity.pfm", "disparity.png"],
        "p_out": ["p_out.pfm", "p_out.png"],
        "semi-dense map": ["disparity_semidense.pfm", "disparity_semidense.png"],
        "raw disparity": "raw_disparity.pfm",
        "point cloud": "points.ply",
    }
    notes = {"validated density": f"{100 * info['density']:.1f}% of the pixels (+inf elsewhere in the map)"}
    if "points" in info:
        notes["points"] = f"{info['points']} points in points.ply"
    print_written("kstereo.refine", folder, files, notes)


def _print_batch_written(output: Path) -> None:
    """The closing lines of a batch: the summary, the failures and the pair folders."""
    from kstereo.core.report_lines import print_written
    from kstereo.inference.batch import FAILURES, SUMMARY

    pairs = sorted(p.name for p in output.iterdir() if p.is_dir() and (p / "disparity.pfm").is_file())
    shown = ", ".join(pairs[:5]) + (f" and {len(pairs) - 5} more" if len(pairs) > 5 else "")
    notes = {"pair folders": f"{len(pairs)} complete ({shown}), each with one pair's files"} if pairs else {}
    print_written("kstereo.refine", output, {"summary": SUMMARY, "failures": FAILURES}, notes)


if __name__ == "__main__":
    sys.exit(main())
