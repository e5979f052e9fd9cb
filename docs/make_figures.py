"""Pictures for the documentation, made by the project's own code.

    python docs/make_figures.py            # writes docs/_static/*.png
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kstereo.data.render import render_scene
from kstereo.visualize import colorize, save_png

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


if __name__ == "__main__":
    print(rendered_pair())
