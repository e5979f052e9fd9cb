"""From a rectified pair to a metric point cloud, checked against the truth
========================================================================

Renders one built-in active-stereo scene (a 580 px / 5.5 cm camera, whose ground truth is
known), runs the shipped pipeline, back-projects the validated pixels with the camera's
calibration and writes ``points.ply``. It then compares the points' depth with the depth of
the ground-truth disparity at the same pixels, and draws the cloud seen from above beside the
depth error of each point.

.. code-block:: bash

    python examples/point_cloud.py --output cloud_out
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from kstereo import StereoPipeline
from kstereo.data.io import write_ply
from kstereo.data.render import RenderConfig, render_scene
from kstereo.inference.geometry import StereoCalibration, disparity_to_points


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description="From a rectified pair to a metric point cloud, checked against the truth"
    )
    parser.add_argument("--output", default="cloud_out")
    parser.add_argument("--size", type=int, nargs=2, default=(480, 640), metavar=("H", "W"))
    args = parser.parse_args(argv)
    height, width = args.size
    # the default camera; disparities scaled with the image width so a smaller run stays in range
    scale = width / 640
    config = RenderConfig(
        height=height, width=width, focal=580.0 * scale, min_disparity=20 * scale, max_disparity=150 * scale
    )
    scene = render_scene(2_000_123, config)
    pipe = StereoPipeline.from_pretrained(max_disparity=int(160 * scale))
    out = pipe(scene["left"][None], scene["right"][None])

    # the renderer's principal point is the image centre
    calibration = StereoCalibration(config.focal, config.baseline, (width - 1) / 2, (height - 1) / 2)
    points, index = disparity_to_points(out.disparity[0, 0], calibration, out.validated[0, 0])
    folder = Path(args.output)
    folder.mkdir(parents=True, exist_ok=True)
    write_ply(folder / "points.ply", points.numpy(), scene["left"][0].flatten()[index].numpy())

    truth = scene["disparity"][0].flatten()[index]
    known = torch.isfinite(truth) & (truth > 0)
    true_depth = config.focal * config.baseline / truth[known]
    errors = (points[known, 2] - true_depth).abs() / true_depth
    relative = errors.median()
    result = {"points": int(points.shape[0]), "median_relative_depth_error": float(relative)}
    result["figure"] = draw(points[known], errors)
    result["figure"].savefig(folder / "figure.png", dpi=80)
    print(
        f"{result['points']} points in {folder / 'points.ply'}; median depth error "
        f"{100 * result['median_relative_depth_error']:.2f}% of the true depth"
    )
    return result


def draw(points: torch.Tensor, errors: torch.Tensor):
    """The points seen from above (x against depth, coloured by height) and the histogram of
    their relative depth errors."""
    import matplotlib.pyplot as plt

    figure, (top, spread) = plt.subplots(1, 2, figsize=(10, 3.6))
    step = max(1, points.shape[0] // 20000)  # a subsample keeps the drawing light
    cloud = points[::step].numpy()
    top.scatter(cloud[:, 0], cloud[:, 2], c=-cloud[:, 1], s=0.5, cmap="viridis")
    top.set(xlabel="x [m]", ylabel="depth z [m]", title=f"{points.shape[0]} validated points, from above")
    top.invert_yaxis()
    spread.hist(100 * errors.clamp(max=0.05).numpy(), bins=50, color="tab:blue")
    spread.set(xlabel="|depth error| [% of the true depth], clipped at 5%", ylabel="points", title="depth error")
    figure.tight_layout()
    return figure


if __name__ == "__main__":
    main()
