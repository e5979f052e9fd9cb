"""The camera after the lens: blur, shot and read noise, quantisation."""

from __future__ import annotations

import math

import torch
from kornia.filters import gaussian_blur2d

from kstereo.data.render.config import RenderConfig

__all__ = ["auto_gain", "finish", "gaussian_blur", "quantise"]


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
    """Lens blur, shot and read noise, gain, gamma and quantisation; (C, H, W) in [0, 1].

    The noise has variance ``shot_noise * I + read_noise^2`` at the pixel; the gain amplifies
    signal and noise alike; ``gamma`` encodes ``value ** (1 / gamma)``; the result is rounded
    to ``2^bits - 1`` levels.

    Example:
        >>> out = finish(torch.full((1, 4, 4), 0.5), RenderConfig(), torch.Generator().manual_seed(0))
        >>> bool(((out * 255).round() == out * 255).all())
        True
    """
    image = gaussian_blur(image[None].float(), cfg.blur_sigma)[0]
    noise = torch.randn(image.shape, generator=g) * (cfg.shot_noise * image.clamp_min(0) + cfg.read_noise**2).sqrt()
    value = image + noise
    if cfg.gain != 1:
        value = value * cfg.gain
    if cfg.gamma != 1:
        value = value.clamp(0, 1) ** (1 / cfg.gamma)
    return quantise(value, cfg.bits)


def auto_gain(image: torch.Tensor, cfg: RenderConfig) -> float:
    """Auto exposure: the gain that brings the mean of ``image`` to ``cfg.auto_exposure``, at most ``cfg.gain``.

    Example:
        >>> round(auto_gain(torch.full((1, 4, 4), 0.1), RenderConfig(auto_exposure=0.4, gain=8.0)), 6)
        4.0
        >>> auto_gain(torch.full((1, 4, 4), 0.01), RenderConfig(auto_exposure=0.4, gain=8.0))
        8.0
    """
    mean = float(image.mean())
    return min(cfg.gain, cfg.auto_exposure / max(mean, 1e-6))


def quantise(image: torch.Tensor, bits: int) -> torch.Tensor:
    """Clamp to [0, 1] and round to ``2^bits - 1`` levels.

    Example:
        >>> quantise(torch.tensor([-0.1, 0.5, 0.7, 2.0]), 2)
        tensor([0.0000, 0.6667, 0.6667, 1.0000])
    """
    levels = 2**bits - 1
    return (image.clamp(0, 1) * levels).round() / levels
