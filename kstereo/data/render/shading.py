"""Radiance along rays: albedo texture, the speckle projector with its shadows, ambient light."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from kstereo.data.render.config import RenderConfig
from kstereo.data.render.raytrace import intersect
from kstereo.data.render.scene import Scene
from kstereo.data.render.textures import TEXTURE_KINDS, modulate

__all__ = ["shade"]


def _albedo(scene: Scene, obj: torch.Tensor, point: torch.Tensor, normal: torch.Tensor) -> torch.Tensor:
    """RGB albedo at the hit points, a function of the 3D point: identical in both views."""
    if scene.textures is None:  # every object ``waves``: weak procedural texture (the original one)
        tex = scene.texture[obj]  # (N, 4, 4)
        waves = torch.sin((tex[..., :3] * point[:, None, :]).sum(-1) + tex[..., 3]).mean(-1)
        return scene.albedo[obj] * (1.0 + 0.25 * waves[:, None])
    albedo = scene.albedo[obj]
    rays = (scene.textures.kind == TEXTURE_KINDS.index("waves"))[obj].nonzero().squeeze(1)
    if rays.numel():
        tex = scene.texture[obj[rays]]
        waves = torch.sin((tex[..., :3] * point[rays, None, :]).sum(-1) + tex[..., 3]).mean(-1)
        albedo[rays] = albedo[rays] * (1.0 + 0.25 * waves[:, None])
    return modulate(scene.textures, obj, point, normal, albedo)


def _projector(scene: Scene, cfg: RenderConfig, point, normal, projector_pos) -> tuple[torch.Tensor, torch.Tensor]:
    """Projector irradiance (pattern lookup, Lambert, inverse square) and the unshadowed mask."""
    to_proj = projector_pos - point
    dist = to_proj.norm(dim=-1)
    light_dir = to_proj / dist[:, None]
    cos = (normal * light_dir).sum(-1).clamp_min(0.0)
    rel = point - projector_pos
    fp = cfg.focal * cfg.pattern_scale / 1.13  # projector field of view ~13% wider than the cameras
    hp, wp = scene.pattern.shape[-2:]
    u = fp * rel[:, 0] / rel[:, 2] / (wp / 2)
    v = fp * rel[:, 1] / rel[:, 2] / (hp / 2)
    grid = torch.stack([u, v], -1).float().view(1, 1, -1, 2)
    lit = F.grid_sample(scene.pattern, grid, mode="bilinear", padding_mode="zeros", align_corners=False).view(-1)
    t_shadow, _, _ = intersect(scene, projector_pos, -light_dir, need_normal=False)
    unshadowed = t_shadow >= dist * (1 - 1e-6) - 1e-6
    # inverse-square fall-off, exposed for the middle of the range (geometric mean)
    ref = cfg.focal * cfg.baseline / math.sqrt(cfg.min_disparity * cfg.max_disparity)
    power = cfg.projector_power * (ref / dist) ** 2
    return power * cos * lit.to(point.dtype) * unshadowed, unshadowed


def _ambient(scene: Scene, cfg: RenderConfig, normal: torch.Tensor) -> torch.Tensor | float:
    """Ambient irradiance: uniform, or partly from the scene's ``sun`` direction (hemisphere light)."""
    if cfg.ambient_shading <= 0 or scene.sun is None:
        return cfg.ambient
    facing = 0.5 + 0.5 * (normal @ scene.sun)
    return cfg.ambient * (1 - cfg.ambient_shading + 2 * cfg.ambient_shading * facing.clamp_min(0))


def _vignette(cfg: RenderConfig, dirs: torch.Tensor) -> torch.Tensor:
    """Relative irradiance across the frame: 1 at the centre, ``1 - vignetting`` in the corners."""
    corner = ((cfg.width - 1) ** 2 + (cfg.height - 1) ** 2) / (4 * cfg.focal**2)
    return 1 - cfg.vignetting * ((dirs[:, :2] ** 2).sum(-1) / corner).clamp(max=1)


def shade(scene: Scene, cfg: RenderConfig, origin: torch.Tensor, dirs: torch.Tensor, projector_pos: torch.Tensor):
    """Radiance along rays: (active NIR (N,), passive RGB (N, 3), hit distance, unshadowed).

    The active frame is the grey albedo under ambient light plus the projector, scaled by
    ``exposure`` and the vignetting, through the sensor's saturating response. A projector
    with ``projector_power == 0`` is off: no pattern, no shadow rays.

    Example:
        >>> from kstereo.data.render.scene import as_dtype, sample_scene
        >>> cfg = RenderConfig(height=12, width=16, focal=15.0, min_disparity=1, max_disparity=4)
        >>> scene = as_dtype(sample_scene(0, cfg), torch.float32)
        >>> dirs = torch.tensor([[0.0, 0.0, 1.0]])
        >>> active, passive, t, lit = shade(scene, cfg, torch.zeros(3), dirs, torch.tensor([0.025, 0.0, 0.0]))
        >>> active.shape, passive.shape
        (torch.Size([1]), torch.Size([1, 3]))
    """
    t, obj, normal = intersect(scene, origin, dirs)
    t = torch.where(torch.isfinite(t), t, torch.full_like(t, 1e3))
    point = origin + t[:, None] * dirs
    albedo = _albedo(scene, obj, point, normal)
    grey = albedo.mean(-1)
    if cfg.projector_power > 0:
        projected, unshadowed = _projector(scene, cfg, point, normal, projector_pos)
        radiance = grey * (_ambient(scene, cfg, normal) + projected)
    else:
        unshadowed = torch.zeros_like(t, dtype=torch.bool)
        radiance = grey * _ambient(scene, cfg, normal)
    if cfg.exposure != 1:
        radiance = radiance * cfg.exposure
    if cfg.vignetting > 0:
        radiance = radiance * _vignette(cfg, dirs)
    # sensor response: linear at low light, saturating smoothly (close, bright surfaces)
    active = (1 - torch.exp(-2.0 * radiance)) / (1 - math.exp(-2.0))
    passive = albedo * (0.35 + 0.65 * (normal[:, 2].abs()[:, None]))
    return active, passive, t, unshadowed
