"""Random scene geometry: a slanted background plane, spheres and rotated boxes, and the speckle pattern."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from kstereo.data.render.config import RenderConfig
from kstereo.data.render.pattern import projector_pattern
from kstereo.data.render.textures import TEXTURE_KINDS, Textures

__all__ = ["Scene", "sample_scene", "stream"]


@dataclass
class Scene:
    """Random geometry: a plane, spheres, boxes and cylinders, each with an albedo (RGB) and texture.

    Object ids: 0 the plane, then the spheres, the boxes and the cylinders, in this order.
    """

    plane: torch.Tensor  # (4,) normal (3) and offset: n . X = c
    spheres: torch.Tensor  # (S, 4) centre, radius
    boxes_center: torch.Tensor  # (K, 3)
    boxes_rot: torch.Tensor  # (K, 3, 3) columns: box axes in the world
    boxes_half: torch.Tensor  # (K, 3)
    albedo: torch.Tensor  # (N, 3) plane first, N = 1 + S + K + C
    texture: torch.Tensor  # (N, 4, 4): 4 sinusoids (wave vector 3, phase): the ``waves`` texture
    pattern: torch.Tensor = field(repr=False, default=None)  # (1, 1, Hp, Wp) projector image
    cylinders: torch.Tensor = field(default_factory=lambda: torch.zeros(0, 8, dtype=torch.float64))
    # (C, 8): centre 3, unit axis 3, radius, half length
    textures: Textures | None = None  # other texture kinds; None: every object ``waves``
    sun: torch.Tensor | None = None  # (3,) towards the directional part of the ambient light


def stream(seed: int, index: int) -> torch.Generator:
    """An independent generator for one aspect (``index``) of scene ``seed``.

    Example:
        >>> bool(torch.rand(1, generator=stream(0, 1)) != torch.rand(1, generator=stream(0, 2)))
        True
    """
    state = np.random.SeedSequence([int(seed), int(index)]).generate_state(1, np.uint64)[0]
    return torch.Generator().manual_seed(int(state))


def _uniform(g: torch.Generator):
    def uniform(lo: float, hi: float, *shape: int) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(shape, generator=g, dtype=torch.float64)

    return uniform


def rotation(angles: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``Rz @ Ry @ Rx`` from (N, 3) angles (rad)."""
    a, b, c = angles.unbind(-1)
    ca, sa, cb, sb, cc, sc = a.cos(), a.sin(), b.cos(), b.sin(), c.cos(), c.sin()
    one, zero = torch.ones_like(a), torch.zeros_like(a)
    rx = torch.stack([one, zero, zero, zero, ca, -sa, zero, sa, ca], -1).view(-1, 3, 3)
    ry = torch.stack([cb, zero, sb, zero, one, zero, -sb, zero, cb], -1).view(-1, 3, 3)
    rz = torch.stack([cc, -sc, zero, sc, cc, zero, zero, zero, one], -1).view(-1, 3, 3)
    return rz @ ry @ rx


def _plane(cfg: RenderConfig, uniform) -> tuple[torch.Tensor, torch.Tensor]:
    """A slanted background plane at the far end of the range (n . X = c) and its point on the axis.

    A plane so slanted that a frame corner would come closer than ``max_disparity`` is pushed back.
    """
    fb = cfg.focal * cfg.baseline
    d_bg = float(uniform(cfg.min_disparity, cfg.min_disparity + 0.25 * (cfg.max_disparity - cfg.min_disparity)))
    tilt = uniform(-cfg.plane_tilt, cfg.plane_tilt, 2)
    normal = torch.tensor([math.sin(tilt[0]), math.sin(tilt[1]), -1.0], dtype=torch.float64)
    normal = normal / normal.norm()
    hx, hy = (cfg.width - 1) / (2 * cfg.focal), (cfg.height - 1) / (2 * cfg.focal)
    corners = torch.tensor([[sx * hx, sy * hy, 1.0] for sx in (-1, 1) for sy in (-1, 1)], dtype=torch.float64)
    # depth at a corner ray = depth on the axis * n_z / (n . ray): the plane's nearest corner
    nearest = float((normal[2] / (corners @ normal)).clamp_min(1e-3).min())
    d_bg = min(d_bg, cfg.max_disparity * nearest)
    point = torch.tensor([0.0, 0.0, fb / d_bg], dtype=torch.float64)
    return torch.cat([normal, (normal @ point).view(1)]), point


def sample_scene(seed: int, config: RenderConfig | None = None) -> Scene:
    """Draw a random scene, deterministic in ``seed``.

    The original geometry (plane, spheres, boxes), albedos, ``waves`` textures and pattern come
    from ``seed``'s own generator in their original order; thin structures, slanted planes,
    other texture kinds, dark objects and the ambient light's direction each from a generator
    of their own (:func:`stream`), so the default settings draw the original scenes.

    Example:
        >>> scene = sample_scene(0, RenderConfig(height=48, width=64))
        >>> scene.plane.shape, scene.albedo.shape[0] == 1 + len(scene.spheres) + len(scene.boxes_half)
        (torch.Size([4]), True)
    """
    cfg = config or RenderConfig()
    g = torch.Generator().manual_seed(int(seed))
    uniform = _uniform(g)
    plane, _ = _plane(cfg, uniform)
    n_obj = int(torch.randint(cfg.objects[0], cfg.objects[1] + 1, (1,), generator=g))
    n_sph = int(torch.randint(0, n_obj + 1, (1,), generator=g))
    n_box = n_obj - n_sph
    c_s, z_s = _centres(cfg, uniform, n_sph)
    spheres = torch.cat([c_s, (uniform(0.08, 0.3, n_sph) * z_s).view(-1, 1)], -1)
    c_b, z_b = _centres(cfg, uniform, n_box)
    halves = uniform(0.05, 0.3, n_box, 3) * z_b.view(-1, 1)
    halves[:, 2] = halves[:, 2].clamp(max=0.6 * c_b[:, 2].min().clamp(min=1e-3)) if n_box else halves[:, 2]
    rot = rotation(uniform(-0.6, 0.6, n_box, 3)) if n_box else torch.zeros(0, 3, 3, dtype=torch.float64)
    n_all = 1 + n_sph + n_box
    albedo = uniform(0.35, 0.95, n_all, 3)
    texture = _waves(uniform, n_all)
    pattern = projector_pattern(cfg, g)
    scene = Scene(plane, spheres, c_b, rot, halves, albedo, texture, pattern)
    scene = _add_thin_and_slanted(scene, cfg, stream(seed, 1))
    scene = _add_grilles(scene, cfg, stream(seed, 5))
    return _surfaces(scene, cfg, seed)


def _centres(cfg: RenderConfig, uniform, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Object centres (n, 3) in the view frustum, their disparity in the range; and their depths."""
    fb = cfg.focal * cfg.baseline
    half_w, half_h = cfg.width / (2 * cfg.focal), cfg.height / (2 * cfg.focal)
    disp = uniform(cfg.min_disparity + 10, cfg.max_disparity, n)
    z = fb / disp
    x = uniform(-1.0, 1.0, n) * half_w * z
    y = uniform(-1.0, 1.0, n) * half_h * z
    return torch.stack([x, y, z], -1), z


def _reach(cfg: RenderConfig, centre_z: torch.Tensor, depth_per_length: torch.Tensor) -> torch.Tensor:
    """Largest half length along a direction whose depth share is ``depth_per_length`` that keeps
    the near end within ``max_disparity``."""
    nearest = cfg.focal * cfg.baseline / cfg.max_disparity
    return (centre_z - nearest).clamp_min(0) / depth_per_length.abs().clamp_min(1e-6)


def _poles(cfg: RenderConfig, uniform, n: int) -> torch.Tensor:
    """(n, 8) thin cylinders 1-6 px wide, mostly upright, long enough to cross much of the frame."""
    centre, z = _centres(cfg, uniform, n)
    axis = (rotation(uniform(-0.9, 0.9, n, 3)) @ torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)).view(-1, 3)
    radius = uniform(0.5, 3.0, n) * z / cfg.focal
    half = torch.minimum(uniform(0.3, 0.8, n) * z * cfg.height / cfg.focal, _reach(cfg, z, axis[:, 2]))
    return torch.cat([centre, axis, radius[:, None], half[:, None]], -1)


def _bars(cfg: RenderConfig, uniform, n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Thin boxes (centre, rotation, half sizes): 1-5 px by 1-16 px in section, long, at any roll."""
    centre, z = _centres(cfg, uniform, n)
    rot = rotation(torch.stack([uniform(-0.3, 0.3, n), uniform(-0.3, 0.3, n), uniform(-3.1, 3.1, n)], -1))
    px = z / cfg.focal
    long = torch.minimum(uniform(0.3, 0.8, n) * z * cfg.height / cfg.focal, _reach(cfg, z, rot[:, 2, 1]))
    return centre, rot, torch.stack([uniform(0.5, 2.5, n) * px, long, uniform(0.5, 8.0, n) * px], -1)


def _slabs(cfg: RenderConfig, uniform, n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Large thin boxes whose face normal leans 60-82 degrees from the optical axis (strongly slanted)."""
    centre, z = _centres(cfg, uniform, n)
    angles = torch.stack([uniform(1.05, 1.43, n), torch.zeros(n, dtype=torch.float64), uniform(-3.1, 3.1, n)], -1)
    rot = rotation(angles)  # the thin axis (local z) is the face normal; local y recedes in depth
    span = z * cfg.height / cfg.focal
    receding = torch.minimum(uniform(0.15, 0.4, n) * span, _reach(cfg, z, rot[:, 2, 1]))
    return centre, rot, torch.stack([uniform(0.15, 0.4, n) * span, receding, 2 * z / cfg.focal], -1)


def _add_thin_and_slanted(scene: Scene, cfg: RenderConfig, g: torch.Generator) -> Scene:
    """Thin poles and bars, and strongly slanted planes (``thin_objects``, ``slanted_objects``)."""
    n_thin = int(torch.randint(cfg.thin_objects[0], cfg.thin_objects[1] + 1, (1,), generator=g))
    n_slant = int(torch.randint(cfg.slanted_objects[0], cfg.slanted_objects[1] + 1, (1,), generator=g))
    if n_thin + n_slant == 0:
        return scene
    uniform = _uniform(g)
    n_pole = int(torch.randint(0, n_thin + 1, (1,), generator=g))
    cylinders = _poles(cfg, uniform, n_pole)
    bars, slabs = _bars(cfg, uniform, n_thin - n_pole), _slabs(cfg, uniform, n_slant)
    n_new = n_thin + n_slant
    return replace(
        scene,
        boxes_center=torch.cat([scene.boxes_center, bars[0], slabs[0]]),
        boxes_rot=torch.cat([scene.boxes_rot, bars[1], slabs[1]]),
        boxes_half=torch.cat([scene.boxes_half, bars[2], slabs[2]]),
        cylinders=cylinders,
        albedo=torch.cat([scene.albedo, uniform(0.35, 0.95, n_new, 3)]),
        texture=torch.cat([scene.texture, _waves(uniform, n_new)]),
    )


def _grille(cfg: RenderConfig, uniform, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The thin bars (centres, rotations, half sizes) of one grille: a fence of 6-24 parallel bars
    or a wheel of 8-36 spokes, 0.6-3 px wide with gaps of 1.5-8 px, so that every window over it
    holds bars and the background between them (the classic cause of window fattening inside a
    thin structure: the background seen between a wheel's spokes takes their disparity)."""
    centre, z = _centres(cfg, uniform, 1)
    centre, z = centre[0], z[0]
    px = z / cfg.focal  # metres per pixel at the grille's depth
    frame = rotation(torch.stack([uniform(-0.3, 0.3, 1), uniform(-0.3, 0.3, 1), uniform(-3.1, 3.1, 1)], -1))[0]
    width = uniform(0.6, 3.0) * px
    depth = uniform(0.5, 3.0) * px
    # keep the grille's near end within max_disparity: its plane leans by frame[2, :2]
    reach = _reach(cfg, z.view(1), frame[2, :2].norm().view(1))[0]
    span = torch.minimum(uniform(0.15, 0.45) * cfg.height * px, reach)  # a fence's bar length, a wheel's radius
    if bool(torch.rand((), generator=g) < 0.5):  # a fence
        pitch = width + uniform(1.5, 8.0) * px
        n = min(int(torch.randint(6, 25, (1,), generator=g)), 1 + int(2 * reach / pitch))
        across = (torch.arange(n, dtype=torch.float64) - (n - 1) / 2) * pitch
        local = torch.stack([across, torch.zeros(n).double(), torch.zeros(n).double()], -1)
        angles = torch.zeros(n, dtype=torch.float64)
    else:  # a wheel: spokes from the hub out to the radius
        n = int(torch.randint(8, 37, (1,), generator=g))
        angles = float(uniform(0, math.pi)) + torch.arange(n, dtype=torch.float64) * (2 * math.pi / n)
        # a bar's long axis (local y) turned by the angle points away from the hub: its centre lies
        # half the radius out along it
        local = torch.stack([-angles.sin(), angles.cos(), torch.zeros(n).double()], -1) * (span / 2)
    spin = torch.zeros(n, 3, dtype=torch.float64)
    spin[:, 2] = angles
    rot = frame @ rotation(spin)
    centres = centre + local @ frame.T
    halves = torch.stack([width.expand(n) / 2, span.expand(n) / 2, depth.expand(n) / 2], -1)
    return centres, rot, halves


def _add_grilles(scene: Scene, cfg: RenderConfig, g: torch.Generator) -> Scene:
    """Grilles of thin bars (``grilles``): each a fence or a spoked wheel, its bars of one albedo."""
    n_grilles = int(torch.randint(cfg.grilles[0], cfg.grilles[1] + 1, (1,), generator=g))
    if n_grilles == 0:
        return scene
    uniform = _uniform(g)
    parts = [_grille(cfg, uniform, g) for _ in range(n_grilles)]
    counts = [p[0].shape[0] for p in parts]
    albedo = torch.cat([uniform(0.35, 0.95, 1, 3).expand(k, 3) for k in counts])
    texture = torch.cat([_waves(uniform, 1).expand(k, 4, 4) for k in counts])
    n_box = scene.boxes_half.shape[0]
    first_cylinder = 1 + scene.spheres.shape[0] + n_box  # the bars go in before the cylinders
    return replace(
        scene,
        boxes_center=torch.cat([scene.boxes_center, *(p[0] for p in parts)]),
        boxes_rot=torch.cat([scene.boxes_rot, *(p[1] for p in parts)]),
        boxes_half=torch.cat([scene.boxes_half, *(p[2] for p in parts)]),
        albedo=torch.cat([scene.albedo[:first_cylinder], albedo, scene.albedo[first_cylinder:]]),
        texture=torch.cat([scene.texture[:first_cylinder], texture, scene.texture[first_cylinder:]]),
    )


def _waves(uniform, n: int) -> torch.Tensor:
    """(n, 4, 4) ``waves`` textures: 4 sinusoids, wave vectors up to 60 rad/m, random phases."""
    return torch.cat([uniform(-60.0, 60.0, n, 4, 3), uniform(0, 2 * math.pi, n, 4, 1)], -1)


def _kinds(cfg: RenderConfig, g: torch.Generator, n: int) -> torch.Tensor:
    """(n,) texture kinds drawn with the configured weights."""
    weights = torch.zeros(len(TEXTURE_KINDS), dtype=torch.float64)
    for kind, weight in cfg.textures:
        weights[TEXTURE_KINDS.index(kind)] += weight
    return torch.multinomial(weights, n, replacement=True, generator=g)


def _frames(scene: Scene, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Texture frames (N, 3, 3) and origins (N, 3): the plane's in its plane, boxes' on their faces."""
    uniform = _uniform(g)
    normal = scene.plane[:3]
    e1 = torch.linalg.cross(normal, torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))
    e1 = e1 / e1.norm()
    e2 = torch.linalg.cross(normal, e1)
    angle = float(uniform(0, 2 * math.pi))  # any orientation within the plane
    a, b = math.cos(angle) * e1 + math.sin(angle) * e2, -math.sin(angle) * e1 + math.cos(angle) * e2
    plane_rot = torch.stack([a, b, normal], -1)[None]
    n_round = scene.spheres.shape[0] + scene.cylinders.shape[0]
    round_rot = rotation(uniform(-math.pi, math.pi, n_round, 3)) if n_round else torch.zeros(0, 3, 3).double()
    n_sph = scene.spheres.shape[0]
    rot = torch.cat([plane_rot, round_rot[:n_sph], scene.boxes_rot, round_rot[n_sph:]])
    plane_point = normal * scene.plane[3]
    origin = torch.cat([plane_point[None], scene.spheres[:, :3], scene.boxes_center, scene.cylinders[:, :3]])
    return rot, origin


def _surfaces(scene: Scene, cfg: RenderConfig, seed: int) -> Scene:
    """Texture kinds other than ``waves``, dark objects and the directional ambient light."""
    n = scene.albedo.shape[0]
    if cfg.dark_share > 0:
        g = stream(seed, 3)
        dark = torch.rand(n, generator=g, dtype=torch.float64) < cfg.dark_share
        factor = 0.05 + 0.15 * torch.rand(n, generator=g, dtype=torch.float64)
        scene = replace(scene, albedo=torch.where(dark[:, None], scene.albedo * factor[:, None], scene.albedo))
    if cfg.ambient_shading > 0:
        g = stream(seed, 4)
        sun = torch.rand(3, generator=g, dtype=torch.float64) * torch.tensor([2.0, 1.3, 0.7]).double()
        sun = sun - torch.tensor([1.0, 1.0, 1.0], dtype=torch.float64)  # from above and behind the camera
        scene = replace(scene, sun=sun / sun.norm())
    if tuple(k for k, _ in cfg.textures) == ("waves",):
        return scene
    g = stream(seed, 2)
    kinds = _kinds(cfg, g, n)
    rot, origin = _frames(scene, g)
    uniform = _uniform(g)
    photo = kinds == TEXTURE_KINDS.index("photo")
    px = torch.where(photo, _log_uniform(uniform, cfg.texture_scale, n), _log_uniform(uniform, cfg.texture_period, n))
    depth = torch.cat([(scene.plane[3] / scene.plane[2]).abs().view(1), origin[1:, 2]])
    scale = px * depth / cfg.focal
    contrast = uniform(*cfg.texture_contrast, n)
    index = torch.randint(max(1, len(cfg.photos)), (n,), generator=g)
    return replace(scene, textures=Textures(kinds, rot, origin, scale, contrast, index, tuple(cfg.photos)))


def _log_uniform(uniform, bounds: tuple[float, float], n: int) -> torch.Tensor:
    lo, hi = bounds
    return torch.exp(uniform(math.log(max(lo, 1e-6)), math.log(max(hi, 1e-6)), n))


def as_dtype(scene: Scene, dtype: torch.dtype) -> Scene:
    """The scene's geometry in ``dtype`` (the pattern is kept as it is)."""
    cast = {
        k: getattr(scene, k).to(dtype)
        for k in ("plane", "spheres", "boxes_center", "boxes_rot", "boxes_half", "albedo", "texture", "cylinders")
    }
    textures = scene.textures.to(dtype) if scene.textures is not None else None
    sun = scene.sun.to(dtype) if scene.sun is not None else None
    return Scene(**cast, pattern=scene.pattern, textures=textures, sun=sun)
