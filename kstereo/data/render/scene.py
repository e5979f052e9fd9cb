"""Random scene geometry: a slanted background plane, spheres and rotated boxes, and the speckle pattern."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from kstereo.data.render.config import RenderConfig
from kstereo.data.render.sensor import gaussian_blur

__all__ = ["Scene", "sample_scene"]


@dataclass
class Scene:
    """Random geometry: one plane, spheres and boxes, each with an albedo (RGB) and texture."""

    plane: torch.Tensor  # (4,) normal (3) and offset: n . X = c
    spheres: torch.Tensor  # (S, 4) centre, radius
    boxes_center: torch.Tensor  # (K, 3)
    boxes_rot: torch.Tensor  # (K, 3, 3) columns: box axes in the world
    boxes_half: torch.Tensor  # (K, 3)
    albedo: torch.Tensor  # (1 + S + K, 3) plane first
    texture: torch.Tensor  # (1 + S + K, 4, 4): 4 sinusoids (wave vector 3, phase)
    pattern: torch.Tensor = field(repr=False, default=None)  # (1, 1, Hp, Wp) projector image


def rotation(angles: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``Rz @ Ry @ Rx`` from (N, 3) angles (rad)."""
    a, b, c = angles.unbind(-1)
    ca, sa, cb, sb, cc, sc = a.cos(), a.sin(), b.cos(), b.sin(), c.cos(), c.sin()
    one, zero = torch.ones_like(a), torch.zeros_like(a)
    rx = torch.stack([one, zero, zero, zero, ca, -sa, zero, sa, ca], -1).view(-1, 3, 3)
    ry = torch.stack([cb, zero, sb, zero, one, zero, -sb, zero, cb], -1).view(-1, 3, 3)
    rz = torch.stack([cc, -sc, zero, sc, cc, zero, zero, zero, one], -1).view(-1, 3, 3)
    return rz @ ry @ rx


def sample_scene(seed: int, config: RenderConfig | None = None) -> Scene:
    """Draw a random scene, deterministic in ``seed``.

    Example:
        >>> scene = sample_scene(0, RenderConfig(height=48, width=64))
        >>> scene.plane.shape, scene.albedo.shape[0] == 1 + len(scene.spheres) + len(scene.boxes_half)
        (torch.Size([4]), True)
    """
    cfg = config or RenderConfig()
    g = torch.Generator().manual_seed(int(seed))

    def uniform(lo: float, hi: float, *shape: int) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(shape, generator=g, dtype=torch.float64)

    fb = cfg.focal * cfg.baseline
    # Background: a slanted plane at the far end of the range.
    d_bg = float(uniform(cfg.min_disparity, cfg.min_disparity + 0.25 * (cfg.max_disparity - cfg.min_disparity)))
    tilt = uniform(-0.5, 0.5, 2)
    normal = torch.tensor([math.sin(tilt[0]), math.sin(tilt[1]), -1.0], dtype=torch.float64)
    normal = normal / normal.norm()
    point = torch.tensor([0.0, 0.0, fb / d_bg], dtype=torch.float64)
    plane = torch.cat([normal, (normal @ point).view(1)])

    n_obj = int(torch.randint(cfg.objects[0], cfg.objects[1] + 1, (1,), generator=g))
    n_sph = int(torch.randint(0, n_obj + 1, (1,), generator=g))
    n_box = n_obj - n_sph
    half_w, half_h = cfg.width / (2 * cfg.focal), cfg.height / (2 * cfg.focal)

    def centres(n: int) -> tuple[torch.Tensor, torch.Tensor]:
        disp = uniform(cfg.min_disparity + 10, cfg.max_disparity, n)
        z = fb / disp
        x = uniform(-1.0, 1.0, n) * half_w * z
        y = uniform(-1.0, 1.0, n) * half_h * z
        return torch.stack([x, y, z], -1), z

    c_s, z_s = centres(n_sph)
    spheres = torch.cat([c_s, (uniform(0.08, 0.3, n_sph) * z_s).view(-1, 1)], -1)
    c_b, z_b = centres(n_box)
    halves = uniform(0.05, 0.3, n_box, 3) * z_b.view(-1, 1)
    halves[:, 2] = halves[:, 2].clamp(max=0.6 * c_b[:, 2].min().clamp(min=1e-3)) if n_box else halves[:, 2]
    rot = rotation(uniform(-0.6, 0.6, n_box, 3)) if n_box else torch.zeros(0, 3, 3, dtype=torch.float64)
    n_all = 1 + n_sph + n_box
    albedo = uniform(0.35, 0.95, n_all, 3)
    texture = torch.cat([uniform(-60.0, 60.0, n_all, 4, 3), uniform(0, 2 * math.pi, n_all, 4, 1)], -1)

    # Speckle pattern: random lit pattern pixels, slightly blurred (diffractive optics).
    # one pattern pixel spans ~1.8 camera pixels: dots of 2-3 px, as on real active cameras
    hp, wp = int(cfg.height * cfg.pattern_scale), int(cfg.width * cfg.pattern_scale)
    dots = (torch.rand(1, 1, hp, wp, generator=g) < cfg.dot_density).float()
    dots = dots * uniform(0.6, 1.0, 1, 1, hp, wp).float()
    pattern = gaussian_blur(dots, cfg.dot_size)
    pattern = pattern / pattern.max().clamp_min(1e-6)
    return Scene(plane, spheres, c_b, rot, halves, albedo, texture, pattern)


def as_dtype(scene: Scene, dtype: torch.dtype) -> Scene:
    """The scene's geometry in ``dtype`` (the pattern is kept as it is)."""
    cast = {
        k: getattr(scene, k).to(dtype)
        for k in ("plane", "spheres", "boxes_center", "boxes_rot", "boxes_half", "albedo", "texture")
    }
    return Scene(**cast, pattern=scene.pattern)
