"""Renderer settings, the renderer's version and an honest digest of both (for cache keys)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass

__all__ = ["RENDERER_VERSION", "RenderConfig", "config_digest"]

#: Bump whenever a change of the code (not of a setting) changes what a config renders:
#: :func:`config_digest` and with it every cache key built on it change too.
RENDERER_VERSION = 2


@dataclass
class RenderConfig:
    """Settings of the built-in renderer (defaults: a 640x480 NIR active-stereo camera).

    Attributes:
        height, width: image size.
        focal: focal length in pixels; ``baseline`` in metres.
        min_disparity, max_disparity: disparity range of the scene content (px).
        supersample: rays per pixel side (pixel-area integration).
        blur_sigma: lens blur (px).
        ambient: ambient light in the active (NIR) frames.
        projector_offset: projector position (m) relative to the left camera.
        dot_density, dot_size: speckle pattern: share of lit pattern pixels and dot blur.
        pattern_scale: projector resolution relative to the camera's (sets the dot size).
        shot_noise, read_noise: noise model (variance ``shot * I + read^2``).
        bits: quantisation of the written frames.
        objects: range of the number of foreground objects.

    Example:
        >>> RenderConfig(height=48, width=64).focal
        580.0
    """

    height: int = 480
    width: int = 640
    focal: float = 580.0
    baseline: float = 0.055
    min_disparity: float = 20.0
    max_disparity: float = 150.0
    supersample: int = 2
    blur_sigma: float = 0.5
    ambient: float = 0.12
    projector_offset: tuple[float, float, float] = (0.025, 0.012, 0.0)
    dot_density: float = 0.3
    dot_size: float = 0.6
    pattern_scale: float = 0.65
    shot_noise: float = 0.0015
    read_noise: float = 0.004
    bits: int = 8
    objects: tuple[int, int] = (4, 9)


def config_digest(config: RenderConfig | None = None, *extra: object) -> str:
    """A short digest of the renderer version, every setting of ``config`` and ``extra``.

    Two renders share a digest only if the same code renders the same settings, so a cache
    keyed on it is never reused after either changes.

    Example:
        >>> config_digest() == config_digest(RenderConfig())
        True
        >>> config_digest() == config_digest(RenderConfig(bits=16))
        False
    """
    fields = asdict(config or RenderConfig())
    text = json.dumps([RENDERER_VERSION, fields, [repr(e) for e in extra]], sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:12]
