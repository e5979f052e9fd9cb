"""Renderer settings, the renderer's version and an honest digest of both (for cache keys)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass

from kstereo.data.render.textures import PHOTOS, TEXTURE_KINDS, is_photo

__all__ = ["BITS", "PATTERN_KINDS", "RENDERER_VERSION", "RenderConfig", "config_digest"]

PATTERN_KINDS = ("random", "jittered", "grid")
BITS = (8, 12, 16)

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
        bits: quantisation of the frames: 8, 12 or 16 bits (12-bit frames are written in
            16-bit PNGs).
        objects: range of the number of foreground objects.
        projector_power: projector irradiance at mid-range (0: projector off, passive frames).
        pattern_kind: ``random`` speckle, ``jittered`` (one dot per lattice cell) or ``grid``.
        plane_tilt: largest tilt (rad) of the background plane's normal components.
        thin_objects, slanted_objects: ranges of the number of thin poles and bars (1-6 px
            wide) and of large planes seen at 60-82 degrees.
        grilles: range of the number of grilles: fences of parallel thin bars or spoked wheels,
            whose gaps are narrower than a matching window.
        textures: ``(kind, weight)`` pairs: each object draws its albedo texture kind
            (:data:`~kstereo.data.render.textures.TEXTURE_KINDS`) with these weights.
        photos: the photographs a ``photo`` texture draws from.
        texture_scale: range (px on the image at the object's depth) of one photo pixel;
            ``texture_period``: of one period of the repetitive patterns.
        texture_contrast: range of the relative albedo modulation of textured objects.
        dark_share: probability that an object is dark (albedo x 0.05-0.2).
        ambient_shading: share of the ambient light that comes from one direction (Lambert).
        exposure: radiance scale before the sensor's saturating response.
        gain: analogue gain after the noise (amplifies signal and noise); with auto exposure,
            the largest gain it may choose.
        auto_exposure: target mean of the left active frame (0: off, ``gain`` as it is);
            the gain that reaches it, at most ``gain``, serves both views.
        gamma: output encoding ``value ** (1 / gamma)``.
        vignetting: relative irradiance loss in the image corners.

    The defaults are the original active setting (the ``active`` profile); every added
    setting defaults to leaving those frames unchanged.

    Example:
        >>> RenderConfig(height=48, width=64).focal
        580.0
        >>> RenderConfig(bits=10)
        Traceback (most recent call last):
        ...
        ValueError: RenderConfig: bits=10 is not one of (8, 12, 16)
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
    projector_power: float = 0.6
    pattern_kind: str = "random"
    plane_tilt: float = 0.5
    thin_objects: tuple[int, int] = (0, 0)
    slanted_objects: tuple[int, int] = (0, 0)
    grilles: tuple[int, int] = (0, 0)
    textures: tuple[tuple[str, float], ...] = (("waves", 1.0),)
    photos: tuple[str, ...] = ()
    texture_scale: tuple[float, float] = (0.7, 3.0)
    texture_period: tuple[float, float] = (4.0, 32.0)
    texture_contrast: tuple[float, float] = (0.2, 0.8)
    dark_share: float = 0.0
    ambient_shading: float = 0.0
    exposure: float = 1.0
    gain: float = 1.0
    auto_exposure: float = 0.0
    gamma: float = 1.0
    vignetting: float = 0.0

    def __post_init__(self) -> None:
        problems = self.problems()
        if problems:
            raise ValueError("RenderConfig: " + "; ".join(problems))

    def problems(self) -> list[str]:
        """What is wrong with the settings, one line per field (empty when they are valid)."""
        out = []
        if self.bits not in BITS:
            out.append(f"bits={self.bits} is not one of {BITS}")
        if self.pattern_kind not in PATTERN_KINDS:
            out.append(f"pattern_kind={self.pattern_kind!r} is not one of {PATTERN_KINDS}")
        kinds = [k for k, _ in self.textures]
        if not kinds or any(k not in TEXTURE_KINDS for k in kinds) or any(w <= 0 for _, w in self.textures):
            out.append(f"textures={self.textures!r}: (kind, weight > 0) pairs of {TEXTURE_KINDS}")
        if "photo" in kinds and not self.photos:
            out.append("textures include 'photo' but photos is empty")
        unknown = [p for p in self.photos if not is_photo(p)]
        if unknown:
            out.append(f"photos {unknown} are neither image files nor offline photos {PHOTOS}")
        if not 0 < self.dot_density <= 1:
            out.append(f"dot_density={self.dot_density} is not in (0, 1]")
        for name in ("objects", "thin_objects", "slanted_objects", "grilles", "texture_scale", "texture_period"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                out.append(f"{name}={(lo, hi)} is not a range 0 <= lo <= hi")
        for name in ("projector_power", "ambient", "blur_sigma", "dot_size", "shot_noise", "read_noise"):
            if getattr(self, name) < 0:
                out.append(f"{name}={getattr(self, name)} is negative")
        for name in ("exposure", "gain", "gamma", "pattern_scale", "supersample"):
            if getattr(self, name) <= 0:
                out.append(f"{name}={getattr(self, name)} is not positive")
        for name in ("dark_share", "ambient_shading", "vignetting", "auto_exposure"):
            if not 0 <= getattr(self, name) <= 1:
                out.append(f"{name}={getattr(self, name)} is not in [0, 1]")
        return out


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
