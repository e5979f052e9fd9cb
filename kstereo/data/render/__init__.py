"""Physically based active-stereo renderer: the built-in training and test data.

Each view is ray-traced from a random 3D scene on its own (never warped from the other):
a slanted background plane, spheres and rotated boxes are lit by a speckle projector placed
apart from both cameras, so projector shadows occur. Every pixel integrates ``s x s``
stratified rays over its area, then lens blur, shot and read noise and 8/16-bit
quantisation follow. Ground truth comes from the geometry at pixel centres: float
disparity for both views, the occlusion mask (visible in one camera only) and the projector
shadow mask. A passive render (RGB albedo under ambient light, no projector) comes with it.

Conventions: rectified pair, left camera at the origin, right camera at ``(baseline, 0, 0)``,
pixel centres at integer coordinates; a left pixel at ``x`` matches the right pixel at
``x - d`` with ``d = f * baseline / Z``.

Modules: :mod:`~kstereo.data.render.config` (settings, version, digest),
:mod:`~kstereo.data.render.scene` (random geometry and pattern),
:mod:`~kstereo.data.render.raytrace` (rays and intersections),
:mod:`~kstereo.data.render.shading` (texture, projector, ambient),
:mod:`~kstereo.data.render.sensor` (blur, noise, quantisation),
:mod:`~kstereo.data.render.renderer` (both views and ground truth),
:mod:`~kstereo.data.render.split` (splits on disk, the command line).
"""

from kstereo.data.render.config import RENDERER_VERSION, RenderConfig, config_digest
from kstereo.data.render.renderer import render_scene
from kstereo.data.render.scene import Scene, sample_scene
from kstereo.data.render.split import SPLIT_SEEDS, main, write_split

__all__ = [
    "RENDERER_VERSION",
    "SPLIT_SEEDS",
    "RenderConfig",
    "Scene",
    "config_digest",
    "main",
    "render_scene",
    "sample_scene",
    "write_split",
]
