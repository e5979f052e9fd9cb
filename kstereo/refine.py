"""``python -m kstereo.refine LEFT RIGHT --max-disparity D --output DIR``: semi-dense disparity for a pair.

Writes ``disparity.pfm`` (refined, every pixel), ``p_out.pfm``, ``disparity_semidense.pfm``
(``+inf`` where p_out > threshold), ``raw_disparity.pfm`` and PNG pictures; with
``--calib`` also ``points.ply``, the validated pixels in 3D. Every file is written to a
temporary folder first and moved into place only when all succeeded, so an error never
leaves a half-written result that looks complete.

Many pairs: give two folders (files of the same name are a pair) or ``--pairs LIST`` (a
text file, one ``LEFT RIGHT [NAME]`` per line, paths relative to the list); each pair's
results go to ``DIR/NAME``. A pair that fails is reported in one line and the others go
on; the exit code is then 2.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".tif", ".tiff", ".bmp"}


def _load_pair(left_path: str | Path, right_path: str | Path):
    from kstereo.data.io import image_tensor, read_image

    left, right = read_image(left_path), read_image(right_path)
    if left.shape != right.shape:
        raise ValueError(f"{right_path}: size/channels {right.shape} differ from {left_path}'s {left.shape}")
    return image_tensor(left)[None], image_tensor(right)[None]


def _point_cloud(path: Path, disparity, validated, left, calibration) -> int:
    """Write the validated pixels as a coloured PLY; returns the number of points."""
    from kstereo.data.io import write_ply
    from kstereo.geometry import disparity_to_points

    points, index = disparity_to_points(disparity, calibration, validated)
    colour = left[0].permute(1, 2, 0).reshape(-1, left.shape[1])[index]  # (N, C) in [0, 1]
    write_ply(path, points.numpy(), colour[:, 0].numpy() if colour.shape[1] == 1 else colour[:, :3].numpy())
    return int(points.shape[0])


def refine_pair(pipeline, left_path, right_path, output: Path, calibration=None) -> dict:
    """Run the pipeline on one pair of files and write the results into ``output``.

    Args:
        pipeline: a :class:`~kstereo.pipeline.StereoPipeline`.
        left_path, right_path: the rectified images.
        output: the folder to create (replaced if it exists, only once all files are written).
        calibration: a :class:`~kstereo.geometry.StereoCalibration`; also writes ``points.ply``.

    Returns:
        ``density`` of the validated map, ``output`` and, with a calibration, ``points``.
    """
    from kstereo.data.io import write_pfm
    from kstereo.visualize import colorize, save_png

    left, right = _load_pair(left_path, right_path)
    device = next(pipeline.refiner.parameters()).device
    result = pipeline(left.to(device), right.to(device))
    disparity = result.disparity[0, 0].cpu()
    disp = disparity.numpy()
    p_out = result.p_out[0, 0].cpu().numpy()
    raw = result.raw_disparity[0, 0].cpu().numpy()
    validated = result.validated[0, 0].cpu()
    semi = np.where(validated.numpy(), disp, np.inf)
    info = {"density": float(np.isfinite(semi).mean()), "output": str(output)}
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
        if calibration is not None:
            info["points"] = _point_cloud(staging / "points.ply", disparity, validated, left, calibration)
        if output.exists():
            shutil.rmtree(output)
        staging.replace(output)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return info


def folder_pairs(left_dir: Path, right_dir: Path) -> list[tuple[Path, Path, str]]:
    """Images of the same file name in two folders, as ``(left, right, name)``, sorted.

    Example:
        >>> import tempfile
        >>> root = Path(tempfile.mkdtemp())
        >>> for side in ("L", "R"):
        ...     (root / side).mkdir()
        ...     _ = (root / side / "0001.png").write_bytes(b"")
        >>> [(l.parent.name, r.parent.name, name) for l, r, name in folder_pairs(root / "L", root / "R")]
        [('L', 'R', '0001')]
    """
    lefts = {p.name: p for p in left_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES}
    if not lefts:
        raise ValueError(f"{left_dir}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
    unmatched = sorted(name for name in lefts if not (right_dir / name).is_file())
    if unmatched:
        more = f" and {len(unmatched) - 3} more" if len(unmatched) > 3 else ""
        raise ValueError(f"{right_dir}: no right image for {', '.join(unmatched[:3])}{more}")
    return [(lefts[n], right_dir / n, Path(n).stem) for n in sorted(lefts)]


def list_pairs(path: Path) -> list[tuple[Path, Path, str]]:
    """Pairs of a list file: ``LEFT RIGHT [NAME]`` per line, ``#`` comments, paths relative to it.

    Example:
        >>> import tempfile
        >>> listing = Path(tempfile.mkdtemp()) / "pairs.txt"
        >>> _ = listing.write_text("# left right name\\na/l.png a/r.png first\\nb/l.png b/r.png\\n")
        >>> [(str(l.relative_to(listing.parent)), name) for l, _, name in list_pairs(listing)]
        [('a/l.png', 'first'), ('b/l.png', 'l')]
    """
    if not path.is_file():
        raise FileNotFoundError(f"{path}: pair list not found")
    pairs, names = [], set()
    for number, line in enumerate(path.read_text().splitlines(), 1):
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        if len(fields) not in (2, 3):
            raise ValueError(f"{path}:{number}: expected 'LEFT RIGHT [NAME]', got {line.strip()!r}")
        left, right = (path.parent / f for f in fields[:2])
        name = fields[2] if len(fields) == 3 else left.stem
        if name in names:
            raise ValueError(f"{path}:{number}: output name {name!r} used twice (add a NAME column)")
        names.add(name)
        pairs.append((left, right, name))
    if not pairs:
        raise ValueError(f"{path}: no pairs listed")
    return pairs


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m kstereo.refine",
        description="Semi-dense disparity (and optionally a point cloud) of rectified pairs.",
    )
    parser.add_argument("left", nargs="?", help="left image, or a folder of left images")
    parser.add_argument("right", nargs="?", help="right image, or a folder of right images")
    parser.add_argument("--pairs", default=None, help="text file of 'LEFT RIGHT [NAME]' lines")
    parser.add_argument("--max-disparity", type=int, required=True, help="matcher range in px (below the width)")
    parser.add_argument("--output", required=True, help="result folder (one sub-folder per pair in batch mode)")
    parser.add_argument("--threshold", type=float, default=0.05, help="validated where p_out <= this (0.05)")
    parser.add_argument("--checkpoint", default=None, help="weights or Lightning checkpoint (default: shipped weights)")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    parser.add_argument("--tile", type=int, default=None, help="refine in tiles of this size (bounded memory)")
    parser.add_argument(
        "--calib", default=None, help="'focal,baseline,cx,cy[,doffs]' or a Middlebury calib.txt: also write points.ply"
    )
    return parser


def _pairs(args) -> tuple[list[tuple[Path, Path, str]] | None, str | None]:
    """(pairs, None) for batch mode, (None, None) for one pair, or (None, error)."""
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

    failed = 0
    densities = []
    bar = tqdm(pairs, desc="refining", unit="pair")
    for left, right, name in bar:
        try:
            densities.append(refine_pair(pipeline, left, right, output / name, calibration)["density"])
        except (ValueError, TypeError, OSError) as err:
            failed += 1
            bar.write(f"kstereo.refine: {name}: {err}", file=sys.stderr)
    mean = f", mean validated density {100 * np.mean(densities):.1f}%" if densities else ""
    print(f"wrote {len(pairs) - failed} of {len(pairs)} pairs into {output}{mean}")
    if failed:
        print(f"kstereo.refine: {failed} of {len(pairs)} pairs failed (see above)", file=sys.stderr)
    return 2 if failed else 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)

    def fail(message: str) -> int:
        print(f"kstereo.refine: {message}", file=sys.stderr)
        return 2

    if not 0.0 <= args.threshold <= 1.0:
        return fail(f"--threshold must be in [0, 1], got {args.threshold}")
    try:
        import torch

        from kstereo.geometry import StereoCalibration
        from kstereo.pipeline import StereoPipeline

        if args.device.startswith("cuda") and not torch.cuda.is_available():
            return fail(f"--device {args.device}: no CUDA device is available")
        pairs, error = _pairs(args)
        if error:
            return fail(error)
        calibration = StereoCalibration.parse(args.calib) if args.calib else None
        options = {"tile": args.tile}
        if args.checkpoint:
            pipeline = StereoPipeline.from_checkpoint(
                args.checkpoint, args.max_disparity, args.threshold, args.device, **options
            )
        else:
            pipeline = StereoPipeline.from_pretrained(args.max_disparity, args.threshold, args.device, **options)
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
