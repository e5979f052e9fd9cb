"""One pair's results on disk: PFM maps, colourised PNGs and, with a calibration, a PLY cloud."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from kstereo.core.files import atomic_write
from kstereo.inference.pairs import load_pair

__all__ = ["refine_pair", "refine_pairs", "write_result"]


def _point_cloud(path: Path, disparity, validated, left, calibration) -> int:
    """Write the validated pixels as a coloured PLY; returns the number of points."""
    from kstereo.data.io import write_ply
    from kstereo.inference.geometry import disparity_to_points

    points, index = disparity_to_points(disparity, calibration, validated)
    colour = left[0].permute(1, 2, 0).reshape(-1, left.shape[1])[index]  # (N, C) in [0, 1]
    write_ply(path, points.numpy(), colour[:, 0].numpy() if colour.shape[1] == 1 else colour[:, :3].numpy())
    return int(points.shape[0])


def write_result(result, left: torch.Tensor, output: str | Path, calibration=None, on_staged=None) -> dict:
    """Write one :class:`~kstereo.inference.pipeline.PipelineResult` into the folder ``output``.

    Files: ``disparity.pfm`` (refined; the raw disparity where the pipeline refines the
    candidates alone and a screen refused the pixel), ``p_out.pfm`` (1 at such pixels),
    ``disparity_semidense.pfm``
    (``+inf`` where not validated), ``raw_disparity.pfm``, their PNG pictures and, with a
    calibration, ``points.ply``. The folder appears whole or not at all (it replaces an
    existing one only once every file is written).

    Args:
        result: the pipeline's output for a batch of one.
        left: the left image :math:`(1, C, H, W)`, the cloud's colours.
        output: the folder to write.
        calibration: a :class:`~kstereo.inference.geometry.StereoCalibration`, or ``None``.
        on_staged: called with the returned dictionary once every file is written to the
            temporary folder, just before it is moved into place (a record written there
            exists for every complete folder; :mod:`kstereo.inference.batch` logs there). An
            error it raises leaves no folder.

    Returns:
        ``density`` of the validated map, ``output`` and, with a calibration, ``points``.

    Example:
        >>> import tempfile
        >>> from kstereo.inference import PipelineResult
        >>> d = torch.full((1, 1, 4, 6), 2.0)
        >>> result = PipelineResult(d, torch.zeros_like(d), d, torch.ones_like(d, dtype=torch.bool))
        >>> info = write_result(result, torch.rand(1, 1, 4, 6), Path(tempfile.mkdtemp()) / "pair")
        >>> info["density"], sorted(p.name for p in Path(info["output"]).iterdir())[:2]
        (1.0, ['disparity.pfm', 'disparity.png'])
    """
    from kstereo.core.visualize import colorize, save_png
    from kstereo.data.io import write_pfm

    disparity = result.disparity[0, 0].cpu()
    validated = result.validated[0, 0].cpu()
    disp, p_out = disparity.numpy(), result.p_out[0, 0].cpu().numpy()
    semi = np.where(validated.numpy(), disp, np.inf)
    info = {"density": float(np.isfinite(semi).mean()), "output": str(output)}
    hi = float(np.nanmax(disp)) if np.isfinite(disp).any() else 1.0
    with atomic_write(output, directory=True) as staging:
        write_pfm(staging / "disparity.pfm", disp)
        write_pfm(staging / "p_out.pfm", p_out)
        write_pfm(staging / "disparity_semidense.pfm", semi)
        write_pfm(staging / "raw_disparity.pfm", result.raw_disparity[0, 0].cpu().numpy())
        save_png(staging / "disparity.png", colorize(disp, 0, hi))
        save_png(staging / "p_out.png", colorize(p_out, 0, 1, cmap="viridis"))
        save_png(staging / "disparity_semidense.png", colorize(semi, 0, hi))
        if calibration is not None:
            info["points"] = _point_cloud(staging / "points.ply", disparity, validated, left.cpu(), calibration)
        if on_staged is not None:
            on_staged(info)
    return info


def refine_pair(pipeline, left_path, right_path, output: str | Path, calibration=None) -> dict:
    """Run the pipeline on one pair of files and write the results into ``output``.

    Args:
        pipeline: a :class:`~kstereo.inference.pipeline.StereoPipeline`.
        left_path, right_path: the rectified images.
        output: the folder to create (see :func:`write_result`).
        calibration: a :class:`~kstereo.inference.geometry.StereoCalibration`; also writes ``points.ply``.

    Returns:
        As :func:`write_result`.
    """
    left, right = load_pair(left_path, right_path)
    device = next(pipeline.refiner.parameters()).device
    result = pipeline(left.to(device), right.to(device))
    return write_result(result, left, output, calibration)


def refine_pairs(pipeline, pairs, output: str | Path, calibration=None):
    """Run the pipeline on many pairs of files through :meth:`StereoPipeline.stream
    <kstereo.inference.pipeline.StereoPipeline.stream>` (the next pair is read and matched
    while this one is refined) and write each result into ``output / name``.

    Args:
        pipeline: a :class:`~kstereo.inference.pipeline.StereoPipeline`.
        pairs: ``(left_path, right_path, name)`` triples.
        output: the parent folder.
        calibration: as for :func:`refine_pair`.

    Yields:
        ``(name, info)`` per pair in order: ``info`` as :func:`write_result`, or the error
        (``ValueError``, ``TypeError``, ``OSError``) that stopped this pair; the others go on.

    Example:
        >>> import tempfile
        >>> from kstereo.data.io import write_image
        >>> from kstereo.inference import StereoPipeline
        >>> from kstereo.models import BayesianRefiner
        >>> folder = Path(tempfile.mkdtemp())
        >>> write_image(folder / "l.png", np.random.default_rng(0).random((32, 48), np.float32))
        >>> pairs = [(folder / "l.png", folder / "l.png", "a"), (folder / "l.png", folder / "gone.png", "b")]
        >>> pipe = StereoPipeline(BayesianRefiner(radius=2), max_disparity=16, levels=2)
        >>> [(name, type(info).__name__) for name, info in refine_pairs(pipe, pairs, folder / "out")]
        [('a', 'dict'), ('b', 'DataError')]
    """
    device = next(pipeline.refiner.parameters()).device
    lefts: list = []

    def loaded():
        for left_path, right_path, _ in pairs:
            try:
                left, right = load_pair(left_path, right_path)
            except (ValueError, TypeError, OSError) as err:
                lefts.append(None)
                yield err
                continue
            lefts.append(left)
            yield left.to(device), right.to(device)

    results = pipeline.stream(loaded(), return_exceptions=True)
    for (_, _, name), result in zip(pairs, results, strict=True):
        left = lefts.pop(0)
        if isinstance(result, BaseException):
            yield name, result
            continue
        try:
            yield name, write_result(result, left, Path(output) / name, calibration)
        except (ValueError, TypeError, OSError) as err:
            yield name, err
