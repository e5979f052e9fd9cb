"""The camera mode of ``python -m kstereo.refine``: a live RealSense or a recording, frame by frame.

``--realsense [SERIAL]`` streams a connected camera, ``--recording FILE`` plays a ``.db3`` /
``.bag`` recording. The calibration comes from the IR streams, so the range can be given as a
minimum depth (``--min-depth 0.3``, metres) instead of ``--max-disparity``. Each frame's results
go to ``OUTPUT/frame_NNNNNN`` as the folder mode writes them, with ``points.ply`` in metres;
``OUTPUT/calibration.json`` records the calibration and the range. ``--view`` streams the
frames to a Rerun viewer and ``--rerun-save FILE.rrd`` writes the same to a file.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from kstereo.inference.geometry import StereoCalibration

__all__ = ["add_camera_arguments", "camera_mode", "disparity_range", "dispatch", "run_camera"]

_CAMERA_ONLY = ("min_depth", "frames", "exposure", "rerun_save")


def add_camera_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the camera flags to ``refine``'s parser."""
    group = parser.add_argument_group("RealSense cameras (pip install 'kstereo[realsense]')")
    group.add_argument(
        "--realsense",
        nargs="?",
        const="",
        default=None,
        metavar="SERIAL",
        help="a live camera (the only one, or SERIAL)",
    )
    group.add_argument("--recording", default=None, metavar="FILE", help="a RealSense recording (.db3 or .bag)")
    group.add_argument("--min-depth", type=float, default=None, metavar="M", help="range from the nearest depth (m)")
    group.add_argument("--frames", type=int, default=None, metavar="N", help="stop after N frames")
    group.add_argument("--exposure", type=float, default=None, metavar="US", help="live: manual exposure (us)")
    group.add_argument("--view", action="store_true", help="stream the frames to a Rerun viewer (kstereo[view])")
    group.add_argument("--rerun-save", default=None, metavar="FILE.rrd", help="write the Rerun view to a file")


def camera_mode(args: argparse.Namespace) -> bool:
    """Whether the arguments ask for a camera or a recording."""
    return args.realsense is not None or args.recording is not None


def dispatch(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int | None:
    """Run the camera mode and return its exit code, or ``None`` for the folder/list modes.

    In those modes the camera flags are refused and ``--max-disparity`` is required, as before.
    """
    if camera_mode(args):
        return run_camera(args)
    used = [f"--{name.replace('_', '-')}" for name in _CAMERA_ONLY if getattr(args, name) is not None]
    if used or args.view:
        parser.error(f"{', '.join(used + ['--view'] * args.view)}: only with --realsense or --recording")
    if args.max_disparity is None:
        parser.error("the following arguments are required: --max-disparity")
    return None


def disparity_range(calibration: StereoCalibration, min_depth: float, width: int) -> int:
    """The matcher range (px) that reaches ``min_depth`` metres: :math:`\\lceil f B / Z_{min} - d_{offs} \\rceil`.

    Raises:
        ValueError: the range would not stay below the image width.

    Example:
        >>> disparity_range(StereoCalibration(430.0, 0.05, 423.5, 239.5), 0.3, 848)
        72
        >>> disparity_range(StereoCalibration(430.0, 0.05, 423.5, 239.5), 0.02, 848)
        Traceback (most recent call last):
        ...
        ValueError: --min-depth 0.02 m needs a range of 1075 px, not below the image width 848
    """
    if not min_depth > 0:
        raise ValueError(f"--min-depth must be positive, got {min_depth}")
    d_max = max(1, math.ceil(calibration.focal * calibration.baseline / min_depth - calibration.doffs - 1e-9))
    if d_max >= width:
        raise ValueError(f"--min-depth {min_depth} m needs a range of {d_max} px, not below the image width {width}")
    return d_max


def _argument_error(args: argparse.Namespace) -> str | None:
    if args.realsense is not None and args.recording is not None:
        return "give --realsense or --recording, not both"
    if args.left or args.right or args.pairs:
        return "--realsense / --recording read their own frames: give no LEFT RIGHT or --pairs"
    if args.calib:
        return "--calib: the camera's calibration comes from its IR streams"
    if (args.max_disparity is None) == (args.min_depth is None):
        return "give the range as --max-disparity PX or --min-depth METRES (one of them)"
    if args.frames is not None and args.frames < 1:
        return f"--frames must be at least 1, got {args.frames}"
    if args.exposure is not None and args.recording is not None:
        return "--exposure sets a live camera; a recording keeps its exposure"
    return None


def _open_source(args: argparse.Namespace):
    from kstereo.sources.realsense import RealSenseCamera, RealSenseRecording

    if args.recording is not None:
        return RealSenseRecording(args.recording)
    return RealSenseCamera(args.realsense or None, exposure=args.exposure)


def _refine_frames(args, source, pipeline, output: Path, view, max_disparity: int) -> list[float]:
    """Refine and write each frame; returns the validated densities."""
    from tqdm import tqdm

    from kstereo.inference.outputs import write_result

    device = next(pipeline.refiner.parameters()).device
    densities = []
    bar = tqdm(total=args.frames, desc="refining", unit="frame")
    try:
        for index, (name, pair) in enumerate(source.named()):
            result = pipeline(pair.left.to(device), pair.right.to(device))
            densities.append(write_result(result, pair.left, output / name, pair.calibration)["density"])
            if view is not None:
                view.log(index, pair.left, result)
            bar.update()
            if args.frames is not None and index + 1 >= args.frames:
                break
    except KeyboardInterrupt:
        bar.write("kstereo.refine: stopped", file=sys.stderr)
    finally:
        bar.close()
    return densities


def _write_calibration(
    path: Path, calibration: StereoCalibration, max_disparity: int, origin: str, frames: int
) -> None:
    fields = ("focal", "baseline", "cx", "cy", "doffs")
    record = {name: getattr(calibration, name) for name in fields}
    record.update(unit="m", max_disparity=max_disparity, source=origin, frames=frames)
    path.write_text(json.dumps(record, indent=2) + "\n")


def run_camera(args: argparse.Namespace) -> int:
    """The camera mode of ``refine`` on parsed arguments; returns the exit code (2: an error, in one line)."""

    def fail(message: str) -> int:
        print(f"kstereo.refine: {message}", file=sys.stderr)
        return 2

    error = _argument_error(args)
    if error:
        return fail(error)
    view = source = None
    try:
        import torch

        from kstereo.core.checks import check_probability
        from kstereo.inference.pipeline import pipeline_from_args

        check_probability(args.threshold, "--threshold")
        if args.device.startswith("cuda") and not torch.cuda.is_available():
            return fail(f"--device {args.device}: no CUDA device is available")
        source = _open_source(args)
        calibration = source.calibration
        width, height = source.size
        max_disparity = args.max_disparity or disparity_range(calibration, args.min_depth, width)
        pipeline = pipeline_from_args(args, max_disparity)
        if args.view or args.rerun_save:
            from kstereo.sources.view import RerunView

            view = RerunView(calibration, (height, width), max_disparity, spawn=args.view, save=args.rerun_save)
        output = Path(args.output)
        output.mkdir(parents=True, exist_ok=True)
        densities = _refine_frames(args, source, pipeline, output, view, max_disparity)
        _write_calibration(output / "calibration.json", calibration, max_disparity, source.origin, len(densities))
    except (ValueError, TypeError, OSError, ImportError) as err:
        return fail(str(err))
    finally:
        if view is not None:
            view.close()
        if source is not None:
            source.close()
    if not densities:
        return fail(f"{source.origin}: no IR pair to refine")
    mean = 100 * sum(densities) / len(densities)
    print(f"wrote {len(densities)} frames into {output} (range {max_disparity} px, mean validated density {mean:.1f}%)")
    return 0
