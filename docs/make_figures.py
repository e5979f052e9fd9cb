"""Pictures for the documentation, made by the project's own code.

    python docs/make_figures.py            # writes docs/_static/*.png
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kstereo.core.visualize import colorize, save_png
from kstereo.data.render import render_scene

STATIC = Path(__file__).resolve().parent / "_static"


def rendered_pair(seed: int = 2_000_000) -> Path:
    """Left/right active frames, passive frame, ground-truth disparity, occlusion and shadow."""
    scene = render_scene(seed)
    grey = lambda t: np.repeat((t[0].numpy()[..., None] * 255).astype(np.uint8), 3, -1)  # noqa: E731
    disp = scene["disparity"][0]
    masks = np.zeros((*disp.shape, 3), np.uint8)
    masks[scene["occlusion"][0].numpy()] = (230, 80, 60)
    masks[scene["shadow"][0].numpy()] = (60, 120, 230)
    top = np.concatenate([grey(scene["left"]), grey(scene["right"])], 1)
    rgb = (scene["left_rgb"].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
    bottom = np.concatenate([colorize(disp, float(disp.min()), float(disp.max())), np.maximum(rgb // 2, masks)], 1)
    STATIC.mkdir(exist_ok=True)
    path = STATIC / "rendered_pair.png"
    save_png(path, np.concatenate([top, bottom], 0)[::2, ::2])
    return path


def point_cloud(seed: int = 2_000_123) -> Path:
    """The validated pixels of a rendered frame in 3D (shipped weights), beside the left frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from kstereo import StereoPipeline
    from kstereo.data.render import RenderConfig
    from kstereo.inference.geometry import StereoCalibration, disparity_to_points

    config = RenderConfig()
    scene = render_scene(seed, config)
    out = StereoPipeline.from_pretrained(max_disparity=160)(scene["left"][None], scene["right"][None])
    calib = StereoCalibration(config.focal, config.baseline, (config.width - 1) / 2, (config.height - 1) / 2)
    points, _ = disparity_to_points(out.disparity[0, 0], calib, out.validated[0, 0])
    pick = torch.randperm(points.shape[0], generator=torch.Generator().manual_seed(0))[:40_000]
    xyz = points[pick].numpy()
    fig = plt.figure(figsize=(10, 4.2))
    ax = fig.add_subplot(1, 2, 1)
    ax.imshow(scene["left"][0].numpy(), cmap="gray")
    ax.set_title("left frame")
    ax.axis("off")
    ax = fig.add_subplot(1, 2, 2, projection="3d")
    ax.scatter(xyz[:, 0], xyz[:, 2], -xyz[:, 1], c=xyz[:, 2], cmap="turbo", s=0.3, linewidths=0)
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Z (m)")
    ax.set_zlabel("-Y (m)")
    ax.set_box_aspect(tuple(np.ptp(xyz[:, i]) for i in (0, 2, 1)))  # metric proportions
    ax.view_init(elev=22, azim=-72)
    ax.set_title(f"{points.shape[0]:,} validated points ({100 * out.validated.float().mean():.0f}%)")
    fig.tight_layout()
    path = STATIC / "point_cloud.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


if __name__ == "__main__":
    print(rendered_pair())
    print(point_cloud())
