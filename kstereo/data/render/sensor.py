"""The camera after the lens: blur, shot and read noise, quantisation."""

from __future__ import annotations

import math

import torch
from kornia.filters import gaussian_blur2d

from kstereo.data.render.config import RenderConfig

__all__ = ["finish", "gaussian_blur"]


def gaussian_blur(image: torch.Tensor, sigma: float) -> torch.Tensor:
    """Gaussian blur of a (B, C, H, W) image, ``3 sigma`` kernel radius, replicated border.

    ``sigma <= 0`` returns the image unchanged.

    Example:
        >>> image = torch.zeros(1, 1, 9, 9)
        >>> image[..., 4, 4] = 1.0
        >>> out = gaussian_blur(image, 1.0)
        >>> out.shape, round(float(out.sum()), 5)
        (torch.Size([1, 1, 9, 9]), 1.0)
    """
    if sigma <= 0:
        return image
    radius = max(1, int(math.ceil(3 * sigma)))
    return gaussian_blur2d(image, 2 * radius + 1, (float(sigma), float(sigma)), border_type="replicate")


def finish(image: torch.Tensor, cfg: RenderConfig, g: torch.Generator) -> torch.Tensor:
    """Lens blur, shot and read noise, quantisation; (C, H, W) in [0, 1].

    Example:
        >>> out = finish(torch.full((1, 4, 4), 0.5), RenderConfig(), torch.Generator().manual_seed(0))
        >>> bool(((out * 255).round() == out * 255).all())
        True
    """
    image = gaussian_blur(image[None].float(), cfg.blur_sigma)[0]
    noise = torch.randn(image.shape, generator=g) * (cfg.shot_noise * image.clamp_min(0) + cfg.read_noise**2).sqrt()
    levels = 2**cfg.bits - 1
    return ((image + noise).clamp(0, 1) * levels).round() / levels
