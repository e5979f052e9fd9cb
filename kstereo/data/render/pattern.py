"""The projector's dot pattern: random speckle, a jittered (blue-noise-like) layout or a regular grid."""

from __future__ import annotations

import math

import torch

from kstereo.data.render.config import PATTERN_KINDS, RenderConfig
from kstereo.data.render.sensor import gaussian_blur

__all__ = ["projector_pattern"]


def _lattice(hp: int, wp: int, density: float, g: torch.Generator, jitter: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """Dot positions (rows, columns) on a lattice of one dot per ``1 / density`` pattern pixels."""
    cell = 1.0 / math.sqrt(density)
    margin = 2 * max(hp, wp)  # covers the frame under any rotation of the lattice
    n = int(math.ceil(margin / cell))
    iy, ix = torch.meshgrid(torch.arange(-n, n + 1), torch.arange(-n, n + 1), indexing="ij")
    iy, ix = iy.reshape(-1).double(), ix.reshape(-1).double()
    if jitter:  # one dot anywhere in each cell
        y = (iy + torch.rand(iy.shape, generator=g, dtype=torch.float64)) * cell
        x = (ix + torch.rand(ix.shape, generator=g, dtype=torch.float64)) * cell
    else:  # a regular grid, slightly rotated, at a random phase
        angle = (torch.rand(1, generator=g, dtype=torch.float64) - 0.5) * 0.2
        phase = torch.rand(2, generator=g, dtype=torch.float64) * cell
        ca, sa = angle.cos(), angle.sin()
        y = (sa * ix + ca * iy) * cell + phase[0]
        x = (ca * ix - sa * iy) * cell + phase[1]
    y, x = y + hp / 2, x + wp / 2
    inside = (y >= 0) & (y < hp) & (x >= 0) & (x < wp)
    return y[inside].long(), x[inside].long()


def projector_pattern(cfg: RenderConfig, g: torch.Generator) -> torch.Tensor:
    """The (1, 1, Hp, Wp) projector image in [0, 1], drawn from ``g``.

    ``random`` lights each pattern pixel with probability ``dot_density`` (the original
    speckle), ``jittered`` puts one dot in each cell of a lattice of that density (an even,
    blue-noise-like layout), ``grid`` puts them on a regular, slightly rotated lattice (a
    repetitive pattern along the epipolar lines). Dots have random intensities in [0.6, 1] and
    are blurred by ``dot_size`` (diffractive optics).

    Example:
        >>> cfg = RenderConfig(height=48, width=64, pattern_kind="grid", dot_density=0.1)
        >>> pattern = projector_pattern(cfg, torch.Generator().manual_seed(0))
        >>> pattern.shape, float(pattern.max())
        (torch.Size([1, 1, 31, 41]), 1.0)
    """
    if cfg.pattern_kind not in PATTERN_KINDS:
        raise ValueError(f"unknown pattern_kind {cfg.pattern_kind!r}; known: {', '.join(PATTERN_KINDS)}")
    # one pattern pixel spans ~1.8 camera pixels: dots of 2-3 px, as on real active cameras
    hp, wp = int(cfg.height * cfg.pattern_scale), int(cfg.width * cfg.pattern_scale)
    if cfg.pattern_kind == "random":
        dots = (torch.rand(1, 1, hp, wp, generator=g) < cfg.dot_density).float()
        dots = dots * (0.6 + 0.4 * torch.rand((1, 1, hp, wp), generator=g, dtype=torch.float64)).float()
    else:
        rows, cols = _lattice(hp, wp, cfg.dot_density, g, jitter=cfg.pattern_kind == "jittered")
        dots = torch.zeros(1, 1, hp, wp)
        dots[0, 0, rows, cols] = (0.6 + 0.4 * torch.rand(rows.shape, generator=g, dtype=torch.float64)).float()
    pattern = gaussian_blur(dots, cfg.dot_size)
    return pattern / pattern.max().clamp_min(1e-6)
