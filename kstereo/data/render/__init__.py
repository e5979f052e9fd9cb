"""Physically based active-stereo renderer: the built-in training and test data.

Each view is ray-traced from a random 3D scene on its own (never warped from the other):
a slanted background plane, spheres, rotated boxes and, if asked, thin poles and bars and
strongly slanted planes, lit by a dot projector placed apart from both cameras (so projector
shadows occur) and by ambient light. Albedo textures are functions of the 3D surface point
(weak waves, photographs, stripes, checkers, bricks, or none), identical in both views. Every
pixel integrates ``s x s`` stratified rays over its area, then exposure, vignetting, lens
blur, shot and read noise, gain, gamma and 8/12/16-bit quantisation follow. Ground truth
comes from the geometry at pixel centres: float disparity for both views, the occlusion mask
(visible in one camera only) and the projector shadow mask. A passive render (RGB albedo,
no projector) comes with it.

Domain randomisation: :class:`DomainRanges` samples settings per scene from its seed; named
profiles (``active`` -- the original setting --, ``sparse``, ``ambient``, ``passive``,
``lowlight`` and the training distribution ``randomised``) have disjoint seed blocks per
split (:func:`profile_seed`), and :func:`profile_pairs` renders a profile's test pairs.

Conventions: rectified pair, left camera at the origin, right camera at ``(baseline, 0, 0)``,
pixel centres at integer coordinates; a left pixel at ``x`` matches the right pixel at
``x - d`` with ``d = f * baseline / Z``.

Modules: :mod:`~kstereo.data.render.config` (settings, version, digest),
:mod:`~kstereo.data.render.profiles` (ranges, profiles, seeds),
:mod:`~kstereo.data.render.scene` (random geometry), :mod:`~kstereo.data.render.pattern`
(projector patterns), :mod:`~kstereo.data.render.textures` (surface textures),
:mod:`~kstereo.data.render.raytrace` (rays and intersections),
:mod:`~kstereo.data.render.shading` (albedo, projector, ambient),
:mod:`~kstereo.data.render.sensor` (blur, noise, gain, gamma, quantisation),
:mod:`~kstereo.data.render.renderer` (both views and ground truth),
:mod:`~kstereo.data.render.split` (splits on disk, the command line).

Example:
    >>> from kstereo.data.render import profile_pairs
    >>> pair = next(profile_pairs("lowlight", 1, height=24, width=32))
    >>> pair["name"], tuple(pair["disparity"].shape)
    ('lowlight_2400000', (1, 24, 32))
"""

from kstereo.data.render.config import RENDERER_VERSION, RenderConfig, config_digest
from kstereo.data.render.profiles import (
    PROFILE_NAMES,
    PROFILE_SEED_STRIDE,
    PROFILES,
    SPLIT_SEEDS,
    DomainRanges,
    get_profile,
    profile_seed,
    scaled_config,
)
from kstereo.data.render.renderer import profile_pairs, render_scene
from kstereo.data.render.scene import Scene, sample_scene
from kstereo.data.render.split import main, split_digest, write_split

__all__ = [
    "PROFILES",
    "PROFILE_NAMES",
    "PROFILE_SEED_STRIDE",
    "RENDERER_VERSION",
    "SPLIT_SEEDS",
    "DomainRanges",
    "RenderConfig",
    "Scene",
    "config_digest",
    "get_profile",
    "main",
    "profile_pairs",
    "profile_seed",
    "render_scene",
    "sample_scene",
    "scaled_config",
    "split_digest",
    "write_split",
]
