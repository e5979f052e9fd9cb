"""Both views of a scene, active and passive, with exact ground truth from the geometry, and a
profile's rendered test pairs (:func:`profile_pairs`)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

import torch

from kstereo.data.render.config import RenderConfig
from kstereo.data.render.profiles import DomainRanges, get_profile, profile_seed, scaled_config
from kstereo.data.render.raytrace import camera_rays, intersect
from kstereo.data.render.scene import Scene, as_dtype, sample_scene
from kstereo.data.render.sensor import auto_gain, finish
from kstereo.data.render.shading import shade

__all__ = ["profile_pairs", "render_scene"]


def _pixel_offsets(s: int, g: torch.Generator) -> torch.Tensor:
    """``s x s`` stratified sub-pixel offsets (S, 2), jittered inside each sub-cell."""
    grid = (torch.arange(s, dtype=torch.float64) + 0.5) / s - 0.5
    offsets = torch.stack(torch.meshgrid(grid, grid, indexing="xy"), -1).view(-1, 2)
    return offsets + (torch.rand(offsets.shape, generator=g, dtype=torch.float64) - 0.5) / s


def _left_masks(scene: Scene, cfg: RenderConfig, t: torch.Tensor, dirs: torch.Tensor, disparity, projector):
    """Occlusion (not visible from the right camera) and shadow (not lit) masks of the left view."""
    shape = (1, cfg.height, cfg.width)
    point = t[:, None] * dirs
    to_right = torch.tensor([cfg.baseline, 0.0, 0.0], dtype=torch.float64) - point
    dist = to_right.norm(dim=-1)
    t_r, _, _ = intersect(scene, point, to_right / dist[:, None], need_normal=False)
    x_right = torch.arange(cfg.width).view(1, 1, -1) - disparity
    occlusion = ((t_r < dist * (1 - 1e-6)).view(shape)) | (x_right < -0.5)
    to_proj = projector - point
    d_p = to_proj.norm(dim=-1)
    t_p, _, _ = intersect(scene, point, to_proj / d_p[:, None], need_normal=False)
    return occlusion, (t_p < d_p * (1 - 1e-6)).view(shape)


def render_scene(
    seed: int, config: RenderConfig | None = None, profile: str | DomainRanges | None = None
) -> dict[str, torch.Tensor]:
    """Render one random scene: both views, active and passive, with exact ground truth.

    Args:
        seed: the scene (see :func:`~kstereo.data.render.profiles.profile_seed` for the splits').
        config: base settings (default :class:`RenderConfig`).
        profile: a profile name (:data:`~kstereo.data.render.profiles.PROFILES`) or
            :class:`~kstereo.data.render.profiles.DomainRanges`, sampled from ``seed`` over
            ``config``; ``None`` or ``"active"`` renders ``config`` as it is.

    Returns:
        ``left``, ``right`` (1, H, W) active NIR frames (the sensor's exposure, gain, gamma and
        bit depth); ``left_rgb``, ``right_rgb`` (3, H, W) passive RGB albedo frames (blur,
        noise and bit depth only); ``disparity``, ``disparity_right`` (1, H, W) float ground
        truth at pixel centres; ``occlusion`` and ``shadow`` (1, H, W) bool masks of the
        left view (occlusion: not visible from the right camera; shadow: not lit by the
        projector).

    Example:
        >>> cfg = RenderConfig(height=48, width=64, min_disparity=4, max_disparity=16, supersample=1)
        >>> out = render_scene(0, cfg)
        >>> out["left"].shape, out["disparity"].shape
        (torch.Size([1, 48, 64]), torch.Size([1, 48, 64]))
        >>> passive = render_scene(0, cfg, profile="passive")
        >>> bool(passive["left"].ne(out["left"]).any())
        True
    """
    cfg = config or RenderConfig()
    if profile is not None:
        cfg = get_profile(profile).sample(seed, cfg)
    scene = sample_scene(seed, cfg)
    g = torch.Generator().manual_seed(int(seed) + 7_777_777)
    s = cfg.supersample
    dirs = camera_rays(cfg, _pixel_offsets(s, g))
    centre_dirs = camera_rays(cfg, torch.zeros(1, 2, dtype=torch.float64))
    projector = torch.tensor(cfg.projector_offset, dtype=torch.float64)
    out: dict[str, torch.Tensor] = {}
    frames: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
    fb = cfg.focal * cfg.baseline
    scene32 = as_dtype(scene, torch.float32)  # shading rays in float32; ground truth in float64
    for name, cam in (
        ("left", torch.zeros(3, dtype=torch.float64)),
        ("right", torch.tensor([cfg.baseline, 0.0, 0.0], dtype=torch.float64)),
    ):
        active, passive, _, _ = shade(scene32, cfg, cam.float(), dirs.float(), projector.float())
        active = active.view(s * s, cfg.height, cfg.width).mean(0, keepdim=True)
        passive = passive.view(s * s, cfg.height, cfg.width, 3).mean(0).permute(2, 0, 1)
        frames[name] = active, passive
        t, _, _ = intersect(scene, cam, centre_dirs, need_normal=False)
        depth = (t * centre_dirs[:, 2]).view(1, cfg.height, cfg.width)
        out["disparity" if name == "left" else "disparity_right"] = (fb / depth).float()
        if name == "left":
            out["occlusion"], out["shadow"] = _left_masks(scene, cfg, t, centre_dirs, out["disparity"], projector)
    sensor = replace(cfg, gain=auto_gain(frames["left"][0], cfg)) if cfg.auto_exposure > 0 else cfg
    plain = replace(cfg, gain=1.0, gamma=1.0) if (cfg.gain, cfg.gamma) != (1.0, 1.0) else cfg
    for name, (active, passive) in frames.items():  # noise drawn in the original order
        out[name] = finish(active, sensor, g)
        out[f"{name}_rgb"] = finish(passive, plain, g)
    return {k: out[k] for k in _KEYS}


_KEYS = ("left", "left_rgb", "disparity", "occlusion", "shadow", "right", "right_rgb", "disparity_right")


def profile_pairs(
    profile: str, count: int, height: int = 480, width: int = 640, split: str = "test", first: int = 0
) -> Iterator[dict]:
    """Rendered pairs of a profile's ``split`` (test by default: seeds training never uses):
    scenes ``first`` to ``first + count - 1`` of it.

    Smaller frames scale the focal length and the disparity range with the width
    (:func:`scaled_config`), so the scenes look the same at any size. Each pair is a dict of
    ``name`` (``<profile>_<seed>``), ``left``, ``right`` (1, H, W), ``disparity`` (1, H, W),
    ``occlusion`` and ``shadow`` masks, ``mask`` (``None``: score every pixel) and ``scale`` (1).

    Example:
        >>> pair = next(profile_pairs("passive", 1, height=24, width=32))
        >>> pair["name"], tuple(pair["left"].shape)
        ('passive_2300000', (1, 24, 32))
        >>> next(profile_pairs("passive", 1, height=24, width=32, split="validation", first=8))["name"]
        'passive_1300008'
    """
    base = scaled_config(height, width)
    for i in range(first, first + count):
        seed = profile_seed(profile, split, i)
        out = render_scene(seed, base, profile=profile)
        yield {
            "name": f"{profile}_{seed}",
            **{k: out[k] for k in ("left", "right", "disparity", "occlusion", "shadow")},
            "mask": None,
            "scale": 1.0,
        }
