"""Pictures for the documentation, made by the project's own code.

python docs/make_figures.py            # writes docs/_static/*.png
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kstereo.core.visualize import colorize, save_png
from kstereo.data.render import render_scene

STATIC = Path(__file__).resolve().parent / "_static"


def _pyplot():
    """matplotlib's pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, name: str, dpi: int) -> Path:
    """``fig`` laid out and written to ``docs/_static/<name>``, then closed."""
    fig.tight_layout()
    path = STATIC / name
    fig.savefig(path, dpi=dpi)
    _pyplot().close(fig)
    return path


def _validated_error(ax, out, gt: np.ndarray, known: np.ndarray) -> tuple[float, float]:
    """The pipeline's |error| (0-2 px) where it validated a ``known`` pixel, drawn on ``ax``;
    returns the validated share of the frame and the share of those off by more than 1 px."""
    err = np.abs(out.disparity[0, 0].numpy() - gt)
    valid = out.validated[0, 0].numpy() & known
    ax.imshow(np.where(valid, np.minimum(err, 2.0), np.nan), cmap="inferno", vmin=0, vmax=2)
    return float(valid.mean()), float((err[valid] > 1).mean()) if valid.any() else 0.0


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
    fig = _pyplot().figure(figsize=(10, 4.2))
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
    return _save(fig, "point_cloud.png", 90)


def semi_dense_screens(profile: str = "passive", index: int = 9) -> Path:
    """What each screen of the semi-dense map refuses, on a validation scene of repetitive textures."""
    from kstereo import StereoPipeline
    from kstereo.data.render import profile_seed, scaled_config
    from kstereo.inference.selection import Selection
    from kstereo.matching.cues import cue_map

    scene = render_scene(profile_seed(profile, "validation", index), scaled_config(), profile=profile)
    left, right, gt = scene["left"][None], scene["right"][None], scene["disparity"][0].numpy()
    unchecked = {"min_full_search_margin": None}
    both_sides = {"discontinuity_margin": 3, "low_side_margin": None}  # the margin this figure shows
    selections = {
        "p_out <= 0.05 alone": Selection(discontinuity_margin=0, min_peak_margin=0, **unchecked),
        "and 3 px from raw steps and the edge": Selection(min_peak_margin=0, **both_sides, **unchecked),
        "and peak margin >= 0.2": Selection(min_peak_margin=0.2, **both_sides, **unchecked),
        "and the range's best match": Selection(min_peak_margin=0.2, **both_sides),
    }
    runs = {name: StereoPipeline.from_pretrained(160, selection) for name, selection in selections.items()}
    margin = cue_map(runs["p_out <= 0.05 alone"].matcher.match_with_cues(left, right)[1], "peak_margin")[0, 0]
    fig, axes = _pyplot().subplots(1, 6, figsize=(20, 3.5))
    axes[0].imshow(left[0, 0].numpy(), cmap="gray")
    axes[0].set_title("left (a validation scene)")
    axes[1].imshow(margin.numpy(), cmap="viridis", vmin=0, vmax=0.6)
    axes[1].set_title("coarsest-level peak margin")
    for ax, (name, pipe) in zip(axes[2:], runs.items(), strict=True):
        density, gross = _validated_error(ax, pipe(left, right), gt, np.isfinite(gt))
        ax.set_title(f"{name}\n{100 * density:.1f}% validated, {100 * gross:.1f}% off > 1 px", fontsize=9)
    for ax in axes:
        ax.axis("off")
    return _save(fig, "semi_dense_screens.png", 80)


def low_side_margin(profile: str = "active", index: int = 1) -> Path:
    """The discontinuity margin per side of a raw step: what 1 px on the low side keeps that
    half the window on both sides refused, on a validation scene, and whether it is right."""
    from kstereo import StereoPipeline
    from kstereo.data.render import profile_seed, scaled_config
    from kstereo.inference.selection import Selection

    scene = render_scene(profile_seed(profile, "validation", index), scaled_config(), profile=profile)
    left, right, gt = scene["left"][None], scene["right"][None], scene["disparity"][0].numpy()
    known = np.isfinite(gt) & ~scene["occlusion"][0].numpy()
    both = StereoPipeline.from_pretrained(160, Selection(discontinuity_margin=3, low_side_margin=None))
    sides = StereoPipeline.from_pretrained(160, Selection())  # 2 px, 1 px on the low side
    before, after = both(left, right), sides(left, right)
    fig, axes = _pyplot().subplots(1, 4, figsize=(16, 3.6))
    axes[0].imshow(colorize(after.raw_disparity[0, 0], 0.0, float(np.nanmax(np.where(known, gt, np.nan)))))
    axes[0].set_title("raw disparity (a validation scene)")
    runs = (("3 px on both sides", before), ("2 px, 1 px on the low side", after))
    for ax, (name, out) in zip(axes[1:3], runs, strict=True):
        density, gross = _validated_error(ax, out, gt, known)
        ax.set_title(
            f"validated |error|, {name}\n{100 * density:.1f}% validated, {100 * gross:.2f}% off > 1 px", fontsize=9
        )
    gained = after.validated[0, 0].numpy() & ~before.validated[0, 0].numpy() & known
    wrong = np.abs(after.disparity[0, 0].numpy() - gt) > 1
    picture = np.full((*gt.shape, 3), 235, np.uint8)
    picture[gained & ~wrong] = (40, 160, 70)
    picture[gained & wrong] = (220, 40, 40)
    axes[3].imshow(picture)
    share = 100 * (gained & wrong).sum() / max(int(gained.sum()), 1)
    axes[3].set_title(
        f"kept by the new margins: {100 * gained.mean():.1f}% of the frame\n(red: off > 1 px, {share:.1f}% of them)",
        fontsize=9,
    )
    for ax in axes:
        ax.axis("off")
    return _save(fig, "low_side_margin.png", 80)


def grilles(seeds: tuple[int, ...] = (3_100_002, 3_100_004)) -> Path:
    """Grilles (fences, spoked wheels) in the active setting, at most one other object, seeds no
    split uses, and where the shipped pipeline's validated pixels are off."""
    from dataclasses import replace

    from kstereo import StereoPipeline
    from kstereo.data.render import PROFILES, scaled_config

    profile = replace(PROFILES["active"], grilles=(2, 2))
    base = replace(scaled_config(), objects=(0, 1))
    pipe = StereoPipeline.from_pretrained(160)
    fig, axes = _pyplot().subplots(len(seeds), 3, figsize=(13, 3.4 * len(seeds)), squeeze=False)
    for row, seed in zip(axes, seeds, strict=True):
        scene = render_scene(seed, base, profile=profile)
        gt = scene["disparity"][0].numpy()
        row[0].imshow(scene["left"][0].numpy(), cmap="gray")
        row[0].set_title(f"left (seed {seed})")
        row[1].imshow(gt, cmap="turbo")
        row[1].set_title("ground-truth disparity")
        out = pipe(scene["left"][None], scene["right"][None])
        density, gross = _validated_error(row[2], out, gt, ~scene["occlusion"][0].numpy())
        row[2].set_title(f"validated |error|, 0-2 px: {100 * density:.1f}%, {100 * gross:.1f}% > 1 px")
    for ax in axes.flat:
        ax.axis("off")
    return _save(fig, "grilles.png", 70)


if __name__ == "__main__":
    print(rendered_pair())
    print(point_cloud())
    print(semi_dense_screens())
    print(grilles())
    print(low_side_margin())
