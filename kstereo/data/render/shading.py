"""Radiance along rays: albedo texture, the speckle projector with its shadows, ambient light."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from kstereo.data.render.config import RenderConfig
from kstereo.data.render.raytrace import intersect
from kstereo.data.render.scene import Scene

__all__ = ["shade"]


def shade(scene: Scene, cfg: RenderConfig, origin: torch.Tensor, dirs: torch.Tensor, projector_pos: torch.Tensor):
    """Radiance along rays: (active NIR (N,), passive RGB (N, 3), hit distance, unshadowed)."""
    t, obj, normal = intersect(scene, origin, dirs)
    t = torch.where(torch.isfinite(t), t, torch.full_like(t, 1e3))
    point = origin + t[:, None] * dirs
    # weak procedural texture, a function of the 3D point: identical in both views
    tex = scene.texture[obj]  # (N, 4, 4)
    waves = torch.sin((tex[..., :3] * point[:, None, :]).sum(-1) + tex[..., 3]).mean(-1)
    albedo = scene.albedo[obj] * (1.0 + 0.25 * waves[:, None])
    # projector: pattern lookup, Lambert, inverse square, and its own shadows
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
    power = 0.6 * (ref / dist) ** 2
    grey = albedo.mean(-1)
    radiance = grey * (cfg.ambient + power * cos * lit.to(grey.dtype) * unshadowed)
    # sensor response: linear at low light, saturating smoothly (close, bright surfaces)
    active = (1 - torch.exp(-2.0 * radiance)) / (1 - math.exp(-2.0))
    passive = albedo * (0.35 + 0.65 * (normal[:, 2].abs()[:, None]))
    return active, passive, t, unshadowed
