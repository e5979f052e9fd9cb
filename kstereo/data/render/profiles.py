"""Domain randomisation: ranges of renderer settings sampled per scene, named profiles and their seeds.

A :class:`DomainRanges` holds, per setting of :class:`~kstereo.data.render.RenderConfig`,
either ``None`` (keep the base config's value) or a range sampled once per scene from the
scene's seed, so a seed always gives the same concrete settings.

Profiles (:data:`PROFILES`):

- ``active``: today's built-in setting (nothing sampled; the original frames, bit for bit);
- ``sparse``: 5-15% dots, random or jittered layouts;
- ``ambient``: strong, partly directional ambient light washing out the dots, over
  photographs and repetitive textures;
- ``passive``: projector off, photographs, repetitive, textureless and dark surfaces;
- ``lowlight``: a dark room, a weak projector, high gain and noise;
- ``randomised``: the training distribution, covering all of the above and beyond
  (pattern kinds, exposure, gain, gamma, vignetting, blur 0-1.5 px, noise x0.5-x4,
  8/12/16 bits, thin structures, strongly slanted planes).

The evaluation profiles texture with :data:`~kstereo.data.render.textures.HELD_OUT_PHOTOS`,
photographs ``randomised`` never shows.

Seeds (:func:`profile_seed`): scene ``i`` of a split and profile has seed
``SPLIT_SEEDS[split] + PROFILE_SEED_STRIDE * profile_index + i`` with ``i < 100,000``:
training from 0, validation from 1,000,000, test from 2,000,000, profile ``k`` (its index in
:data:`PROFILE_NAMES`) offset by ``k * 100,000``. ``active``'s seeds are the original ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from kstereo.data.render.config import BITS, PATTERN_KINDS, RenderConfig
from kstereo.data.render.textures import HELD_OUT_PHOTOS, PHOTOS, TEXTURE_KINDS, TRAINING_PHOTOS, is_photo

__all__ = [
    "PROFILES",
    "PROFILE_NAMES",
    "PROFILE_SEED_STRIDE",
    "SPLIT_SEEDS",
    "DomainRanges",
    "get_profile",
    "profile_seed",
    "scaled_config",
]

#: First seed of each split: disjoint ranges, so no test scene is ever a training scene.
SPLIT_SEEDS = {"training": 0, "validation": 1_000_000, "test": 2_000_000}
#: Seeds per profile within a split.
PROFILE_SEED_STRIDE = 100_000

Range = tuple[float, float]
# settings drawn log-uniformly (scale-like); the others uniformly
_LOG = {"projector_power", "ambient", "exposure", "gain", "noise"}
# where each sampled value must lie
_BOUNDS = {
    "projector_power": (0.0, 10.0),
    "ambient": (0.0, 10.0),
    "dot_density": (1e-3, 1.0),
    "dot_size": (0.0, 5.0),
    "pattern_scale": (0.1, 2.0),
    "ambient_shading": (0.0, 1.0),
    "exposure": (1e-3, 100.0),
    "gain": (1e-3, 100.0),
    "auto_exposure": (0.0, 1.0),
    "gamma": (0.1, 10.0),
    "vignetting": (0.0, 1.0),
    "blur_sigma": (0.0, 5.0),
    "noise": (1e-3, 100.0),
    "plane_tilt": (0.0, 1.2),
}
_TARGET = {"pattern_kinds": "pattern_kind"}  # a choice among several drawn into the config's field


@dataclass(frozen=True)
class DomainRanges:
    """Ranges of renderer settings, sampled per scene from its seed; ``None`` keeps the base value.

    Attributes:
        name: the profile's name (in errors and digests).
        projector_power, ambient, exposure, gain: ``(lo, hi)``, drawn log-uniformly (a ``lo``
            of 0 draws uniformly).
        projector_off: probability that the projector is off (a passive scene).
        dot_density, dot_size, pattern_scale, ambient_shading, auto_exposure, gamma, vignetting,
            blur_sigma, plane_tilt: ``(lo, hi)``, drawn uniformly.
        noise: ``(lo, hi)`` factor on the noise's standard deviation (shot and read), log-uniform.
        pattern_kinds, bits: the choices, drawn uniformly.
        textures, photos, texture_scale, texture_period, texture_contrast, dark_share,
            thin_objects, slanted_objects, grilles: passed to the config as they are (drawn per
            object).

    Example:
        >>> ranges = DomainRanges("dim", ambient=(0.01, 0.05), bits=(8, 12))
        >>> cfg = ranges.sample(3)
        >>> 0.01 <= cfg.ambient <= 0.05, cfg.bits in (8, 12), cfg == ranges.sample(3)
        (True, True, True)
        >>> DomainRanges("bad", dot_density=(0.6, 0.2), bits=(10,))  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: DomainRanges 'bad': dot_density=(0.6, 0.2) is not a range ...; bits=(10,): choose from (8, 12, 16)
    """

    name: str = "custom"
    projector_power: Range | None = None
    projector_off: float = 0.0
    ambient: Range | None = None
    dot_density: Range | None = None
    dot_size: Range | None = None
    pattern_scale: Range | None = None
    pattern_kinds: tuple[str, ...] | None = None
    ambient_shading: Range | None = None
    exposure: Range | None = None
    gain: Range | None = None
    auto_exposure: Range | None = None
    gamma: Range | None = None
    vignetting: Range | None = None
    blur_sigma: Range | None = None
    noise: Range | None = None
    bits: tuple[int, ...] | None = None
    plane_tilt: Range | None = None
    textures: tuple[tuple[str, float], ...] | None = None
    photos: tuple[str, ...] | None = None
    texture_scale: Range | None = None
    texture_period: Range | None = None
    texture_contrast: Range | None = None
    dark_share: float | None = None
    thin_objects: tuple[int, int] | None = None
    slanted_objects: tuple[int, int] | None = None
    grilles: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        problems = self.problems()
        if problems:
            raise ValueError(f"DomainRanges {self.name!r}: " + "; ".join(problems))

    def problems(self) -> list[str]:
        """What is wrong with the ranges, one entry per field (empty when they are valid)."""
        out = []
        for key, (lo, hi) in _BOUNDS.items():
            value = getattr(self, key)
            if value is not None and not (len(value) == 2 and lo <= value[0] <= value[1] <= hi):
                out.append(f"{key}={value} is not a range lo <= hi inside {(lo, hi)}")
        for key, choices in (("pattern_kinds", PATTERN_KINDS), ("bits", BITS)):
            value = getattr(self, key)
            if value is not None and (not value or any(v not in choices for v in value)):
                out.append(f"{key}={value}: choose from {choices}")
        if self.photos is not None and (not self.photos or not all(is_photo(p) for p in self.photos)):
            out.append(f"photos={self.photos}: image files or offline photos of {PHOTOS}")
        if self.textures is not None and (
            not self.textures or any(k not in TEXTURE_KINDS or w <= 0 for k, w in self.textures)
        ):
            out.append(f"textures={self.textures}: (kind, weight > 0) pairs of {TEXTURE_KINDS}")
        for key in ("projector_off", "dark_share"):
            value = getattr(self, key)
            if value is not None and not 0 <= value <= 1:
                out.append(f"{key}={value} is not a probability")
        return out

    def sample(self, seed: int, base: RenderConfig | None = None) -> RenderConfig:
        """The concrete settings of scene ``seed``: ``base`` with each range drawn (deterministic).

        Each setting has a generator of its own, so adding a range leaves the others' draws as
        they were. Ranges that are all ``None`` return ``base`` itself.
        """
        base = base or RenderConfig()
        changes: dict = {}
        for index, f in enumerate(fields(self)):
            value = getattr(self, f.name)
            if f.name in ("name", "projector_off") or value is None:
                continue
            rng = np.random.default_rng([int(seed), 0xD0, index])
            changes[_TARGET.get(f.name, f.name)] = _draw(f.name, value, rng)
        if self.projector_off > 0 and np.random.default_rng([int(seed), 0xD0, 999]).random() < self.projector_off:
            changes["projector_power"] = 0.0
        if "noise" in changes:
            factor = changes.pop("noise")
            changes["shot_noise"], changes["read_noise"] = base.shot_noise * factor**2, base.read_noise * factor
        return replace(base, **changes) if changes else base


def _draw(name: str, value, rng: np.random.Generator):
    """One setting's concrete value from its range or choices."""
    if name in _TARGET or name == "bits":
        return value[int(rng.integers(len(value)))]
    if name not in _BOUNDS:
        return value  # per-object distributions: passed on as they are
    lo, hi = value
    if name in _LOG and lo > 0:
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
    return float(rng.uniform(lo, hi))


_SHARED_TEXTURES = (("photo", 3.0), ("stripes", 1.0), ("checker", 1.0), ("bricks", 1.0), ("flat", 0.7), ("waves", 0.7))

PROFILES: dict[str, DomainRanges] = {
    "active": DomainRanges("active"),
    "sparse": DomainRanges(
        "sparse",
        dot_density=(0.05, 0.15),
        dot_size=(0.5, 0.9),
        pattern_kinds=("random", "jittered"),
    ),
    "ambient": DomainRanges(
        "ambient",
        ambient=(0.3, 0.7),
        projector_power=(0.3, 0.6),
        ambient_shading=(0.3, 0.7),
        textures=_SHARED_TEXTURES,
        photos=HELD_OUT_PHOTOS,
        dark_share=0.05,
    ),
    "passive": DomainRanges(
        "passive",
        projector_off=1.0,
        ambient=(0.3, 0.7),
        ambient_shading=(0.2, 0.8),
        textures=_SHARED_TEXTURES,
        photos=HELD_OUT_PHOTOS,
        dark_share=0.1,
    ),
    "lowlight": DomainRanges(
        "lowlight",
        ambient=(0.003, 0.02),
        projector_power=(0.06, 0.15),
        gain=(2.0, 4.0),
        noise=(1.5, 3.0),
    ),
    "randomised": DomainRanges(
        "randomised",
        projector_power=(0.1, 1.0),
        projector_off=0.15,
        ambient=(0.003, 1.0),
        dot_density=(0.05, 0.5),
        dot_size=(0.4, 1.2),
        pattern_scale=(0.5, 0.9),
        pattern_kinds=PATTERN_KINDS,
        ambient_shading=(0.0, 0.8),
        exposure=(0.7, 1.4),
        gain=(1.0, 6.0),
        auto_exposure=(0.15, 0.5),
        gamma=(0.8, 2.2),
        vignetting=(0.0, 0.5),
        blur_sigma=(0.0, 1.5),
        noise=(0.5, 4.0),
        bits=BITS,
        plane_tilt=(0.2, 0.9),
        textures=_SHARED_TEXTURES,
        photos=TRAINING_PHOTOS,
        texture_scale=(0.5, 4.0),
        texture_period=(3.0, 40.0),
        dark_share=0.15,
        thin_objects=(0, 3),
        slanted_objects=(0, 2),
    ),
}
#: Profile names in seed order (the index sets the seed block, see :func:`profile_seed`).
PROFILE_NAMES = tuple(PROFILES)


def get_profile(profile: str | DomainRanges) -> DomainRanges:
    """The named profile (a :class:`DomainRanges` passes through).

    Example:
        >>> get_profile("sparse").dot_density
        (0.05, 0.15)
        >>> get_profile("sunny")
        Traceback (most recent call last):
        ...
        ValueError: unknown render profile 'sunny'; known: active, sparse, ambient, passive, lowlight, randomised
    """
    if isinstance(profile, DomainRanges):
        return profile
    if profile not in PROFILES:
        raise ValueError(f"unknown render profile {profile!r}; known: {', '.join(PROFILE_NAMES)}")
    return PROFILES[profile]


def profile_seed(profile: str, split: str = "test", index: int = 0) -> int:
    """Seed of scene ``index`` of ``split`` (``training``, ``validation``, ``test``) in ``profile``.

    Example:
        >>> profile_seed("active", "test"), profile_seed("passive", "test", 7), profile_seed("randomised", "training")
        (2000000, 2300007, 500000)
    """
    get_profile(profile)
    if split not in SPLIT_SEEDS:
        raise ValueError(f"unknown split {split!r}; known: {', '.join(SPLIT_SEEDS)}")
    if not 0 <= index < PROFILE_SEED_STRIDE:
        raise ValueError(f"scene index {index} is outside [0, {PROFILE_SEED_STRIDE})")
    return SPLIT_SEEDS[split] + PROFILE_SEED_STRIDE * PROFILE_NAMES.index(profile) + index


def scaled_config(height: int = 480, width: int = 640, **changes) -> RenderConfig:
    """The default camera at another size: focal length and disparity range scale with the width.

    Example:
        >>> cfg = scaled_config(240, 320)
        >>> cfg.focal, cfg.min_disparity, cfg.max_disparity
        (290.0, 10.0, 75.0)
    """
    base = RenderConfig()
    scale = width / base.width
    return RenderConfig(
        height=height, width=width, focal=base.focal * scale, min_disparity=base.min_disparity * scale,
        max_disparity=base.max_disparity * scale, **changes,
    )  # fmt: skip
