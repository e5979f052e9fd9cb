"""The picture of docs/realsense.rst, made from a rendered RealSense recording through the CLI.

Renders one scene at D4xx-like settings (848x480, fx 430 px, 50 mm), records it through an
``rs.software_device`` (as a camera's IR 1 / IR 2 at Y8), runs
``python -m kstereo.refine --recording ... --min-depth 0.3`` on the recording and draws the
left IR frame, the semi-dense disparity, p_out and the metric cloud. Prints the median
relative depth error of the cloud against the renderer's truth.

    python docs/make_realsense_figure.py       # writes docs/_static/realsense_recording.png
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

STATIC = Path(__file__).resolve().parent / "_static"
SEED = 2_000_123


def render_recording(folder: Path) -> tuple[Path, dict, object]:
    """A one-frame recording of a RealSense-like render; returns ``(path, scene, config)``."""
    from kstereo.data.render import RenderConfig, render_scene
    from kstereo.inference.geometry import StereoCalibration
    from kstereo.sources import write_recording

    config = RenderConfig(height=480, width=848, focal=430.0, baseline=0.05, min_disparity=12.0, max_disparity=60.0)
    scene = render_scene(SEED, config)
    calibration = StereoCalibration(config.focal, config.baseline, (config.width - 1) / 2, (config.height - 1) / 2)
    path = folder / "rendered.db3"
    write_recording(path, [(scene["left"], scene["right"])], calibration)
    return path, scene, config


def read_points(path: Path) -> np.ndarray:
    """The ``(N, 3)`` points of a PLY written by :func:`kstereo.data.io.write_ply` (grey colours)."""
    header, body = path.read_bytes().split(b"end_header\n", 1)
    count = int(header.decode().splitlines()[2].split()[-1])
    dtype = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")]
    vertices = np.frombuffer(body, dtype=dtype, count=count)
    return np.stack([vertices[a] for a in "xyz"], 1).astype(np.float64)


def depth_error(frame: Path, scene: dict, config) -> float:
    """Median relative depth error of ``points.ply`` against the rendered truth."""
    from kstereo.data.io import read_pfm

    validated = np.isfinite(read_pfm(frame / "disparity_semidense.pfm"))
    z = read_points(frame / "points.ply")[:, 2]
    truth = scene["disparity"][0].numpy()[validated]
    known = np.isfinite(truth) & (truth > 0)
    true_z = config.focal * config.baseline / truth[known]
    return float(np.median(np.abs(z[known] - true_z) / true_z))


def draw(frame: Path, left: np.ndarray, error: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from skimage import io as skio

    points = read_points(frame / "points.ply")
    pick = np.random.default_rng(0).permutation(len(points))[:40_000]
    xyz = points[pick]
    fig = plt.figure(figsize=(12, 7.2))
    panels = [
        (left, "left IR (Y8, dots on)", "gray"),
        (skio.imread(frame / "disparity_semidense.png"), "semi-dense disparity (p_out <= 0.05)", None),
        (skio.imread(frame / "p_out.png"), "p_out (0 purple, 1 yellow)", None),
    ]
    for index, (image, title, cmap) in enumerate(panels):
        ax = fig.add_subplot(2, 2, index + 1)
        ax.imshow(image, cmap=cmap)
        ax.set_title(title)
        ax.axis("off")
    ax = fig.add_subplot(2, 2, 4, projection="3d")
    ax.scatter(xyz[:, 0], xyz[:, 2], -xyz[:, 1], c=xyz[:, 2], cmap="turbo", s=0.3, linewidths=0)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_zlabel("-y (m)")
    low, high = np.percentile(xyz, [1, 99], axis=0)  # a few stray points would shrink the scene
    ax.set_xlim(low[0], high[0])
    ax.set_ylim(low[2], high[2])
    ax.set_zlim(-high[1], -low[1])
    ax.set_box_aspect((high[0] - low[0], high[2] - low[2], high[1] - low[1]), zoom=1.1)
    ax.view_init(elev=18, azim=-68)
    ax.set_title(f"points.ply: {len(points):,} points, median depth error {100 * error:.2f}%")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main() -> Path:
    from kstereo.refine import main as refine

    with tempfile.TemporaryDirectory() as tmp:
        recording, scene, config = render_recording(Path(tmp))
        output = Path(tmp) / "out"
        if refine(["--recording", str(recording), "--min-depth", "0.3", "--output", str(output)]) != 0:
            raise SystemExit("kstereo.refine failed on the rendered recording")
        frame = output / "frame_000000"
        error = depth_error(frame, scene, config)
        record = json.loads((output / "calibration.json").read_text())
        STATIC.mkdir(exist_ok=True)
        path = STATIC / "realsense_recording.png"
        draw(frame, scene["left"][0].numpy(), error, path)
    print(f"{path}: range {record['max_disparity']} px, median relative depth error {100 * error:.2f}%")
    return path


if __name__ == "__main__":
    main()
