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
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

__all__ = ["RenderConfig", "Scene", "render_scene", "sample_scene", "write_split"]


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


def _rotation(angles: torch.Tensor) -> torch.Tensor:
    a, b, c = angles.unbind(-1)
    ca, sa, cb, sb, cc, sc = a.cos(), a.sin(), b.cos(), b.sin(), c.cos(), c.sin()
    one, zero = torch.ones_like(a), torch.zeros_like(a)
    rx = torch.stack([one, zero, zero, zero, ca, -sa, zero, sa, ca], -1).view(-1, 3, 3)
    ry = torch.stack([cb, zero, sb, zero, one, zero, -sb, zero, cb], -1).view(-1, 3, 3)
    rz = torch.stack([cc, -sc, zero, sc, cc, zero, zero, zero, one], -1).view(-1, 3, 3)
    return rz @ ry @ rx


def sample_scene(seed: int, config: RenderConfig | None = None) -> Scene:
    """Draw a random scene, deterministic in ``seed``."""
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
    rot = _rotation(uniform(-0.6, 0.6, n_box, 3)) if n_box else torch.zeros(0, 3, 3, dtype=torch.float64)
    n_all = 1 + n_sph + n_box
    albedo = uniform(0.35, 0.95, n_all, 3)
    texture = torch.cat([uniform(-60.0, 60.0, n_all, 4, 3), uniform(0, 2 * math.pi, n_all, 4, 1)], -1)

    # Speckle pattern: random lit pattern pixels, slightly blurred (diffractive optics).
    # one pattern pixel spans ~1.8 camera pixels: dots of 2-3 px, as on real active cameras
    hp, wp = int(cfg.height * cfg.pattern_scale), int(cfg.width * cfg.pattern_scale)
    dots = (torch.rand(1, 1, hp, wp, generator=g) < cfg.dot_density).float()
    dots = dots * uniform(0.6, 1.0, 1, 1, hp, wp).float()
    pattern = _gaussian_blur(dots, cfg.dot_size)
    pattern = pattern / pattern.max().clamp_min(1e-6)
    return Scene(plane, spheres, c_b, rot, halves, albedo, texture, pattern)


def _as_dtype(scene: Scene, dtype: torch.dtype) -> Scene:
    cast = {
        k: getattr(scene, k).to(dtype)
        for k in ("plane", "spheres", "boxes_center", "boxes_rot", "boxes_half", "albedo", "texture")
    }
    return Scene(**cast, pattern=scene.pattern)


def _gaussian_blur(image: torch.Tensor, sigma: float) -> torch.Tensor:
    if sigma <= 0:
        return image
    radius = max(1, int(math.ceil(3 * sigma)))
    x = torch.arange(-radius, radius + 1, dtype=image.dtype)
    k = torch.exp(-0.5 * (x / sigma) ** 2)
    k = k / k.sum()
    channels = image.shape[1]
    image = F.pad(image, (radius, radius, radius, radius), mode="replicate")
    image = F.conv2d(image, k.view(1, 1, 1, -1).repeat(channels, 1, 1, 1), groups=channels)
    return F.conv2d(image, k.view(1, 1, -1, 1).repeat(channels, 1, 1, 1), groups=channels)


def _ray_sphere(o: torch.Tensor, dirs: torch.Tensor, centre: torch.Tensor, radius: torch.Tensor) -> torch.Tensor:
    """Nearest positive hit distance of each ray with a sphere (inf on a miss)."""
    oc = o - centre
    b = (dirs * oc).sum(-1)
    a = (dirs * dirs).sum(-1)
    c = (oc * oc).sum(-1) - radius**2
    disc = b * b - a * c
    root = disc.clamp_min(0).sqrt()
    t0, t1 = (-b - root) / a, (-b + root) / a
    t = torch.where(t0 > 1e-6, t0, t1)
    return torch.where((disc >= 0) & (t > 1e-6), t, torch.full_like(t, math.inf))


def _ray_box(o: torch.Tensor, dirs: torch.Tensor, centre, rot, half) -> tuple[torch.Tensor, torch.Tensor]:
    """Slab test in the box frame: hit distance (inf on a miss) and entry axis."""
    lo = (o - centre) @ rot
    ld = dirs @ rot
    ld = torch.where(ld.abs() < 1e-12, torch.full_like(ld, 1e-12), ld)
    ta, tb = (-half - lo) / ld, (half - lo) / ld
    t_in, axis = torch.minimum(ta, tb).max(-1)
    t_out = torch.maximum(ta, tb).min(-1).values
    t = torch.where(t_in > 1e-6, t_in, t_out)
    return torch.where((t_out >= t_in) & (t > 1e-6), t, torch.full_like(t, math.inf)), axis


def _intersect(
    scene: Scene, origin: torch.Tensor, dirs: torch.Tensor, need_normal: bool = True
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Nearest hit of rays ``origin + t * dirs`` (N, 3): distance t, object id, normal.

    Each object is tested only on the rays that pass its bounding sphere, and normals are
    computed once, for the final hit.
    """
    n = dirs.shape[0]
    o = origin.expand_as(dirs) if origin.dim() == 1 else origin
    normal, offset = scene.plane[:3], scene.plane[3]
    denom = dirs @ normal
    t = (offset - o @ normal) / torch.where(denom.abs() > 1e-12, denom, torch.full_like(denom, 1e-12))
    best_t = torch.where(t > 1e-6, t, torch.full_like(t, math.inf))
    best_id = torch.zeros(n, dtype=torch.long)
    n_sph = scene.spheres.shape[0]
    bounds = [(sph[:3], sph[3]) for sph in scene.spheres] + [
        (c, h.norm()) for c, h in zip(scene.boxes_center, scene.boxes_half, strict=True)
    ]
    single_origin = origin.dim() == 1
    dir_sq = (dirs * dirs).sum(-1)
    for i, (centre, radius) in enumerate(bounds):
        # cheap bounding-sphere cull, then the exact test on the surviving rays
        if single_origin:  # one matrix-vector product per object
            oc = origin - centre
            b = dirs @ oc
            c = (oc * oc).sum() - (radius * 1.0001) ** 2
            cand = ((b * b - dir_sq * c >= 0) & ((b < 0) | (c < 0))).nonzero().squeeze(1)
        else:
            cand = torch.isfinite(_ray_sphere(o, dirs, centre, radius * 1.0001)).nonzero().squeeze(1)
        if cand.numel() == 0:
            continue
        if i < n_sph:
            t = _ray_sphere(o[cand], dirs[cand], centre, radius)
        else:
            k = i - n_sph
            t, _ = _ray_box(o[cand], dirs[cand], scene.boxes_center[k], scene.boxes_rot[k], scene.boxes_half[k])
        closer = t < best_t[cand]
        sel = cand[closer]
        best_t[sel] = t[closer]
        best_id[sel] = 1 + i
    if not need_normal:
        return best_t, best_id, None
    normals = normal.expand(n, 3) * -denom.sign()[:, None]
    normals = normals.clone()
    for i in range(len(bounds)):
        rays = (best_id == 1 + i).nonzero().squeeze(1)
        if rays.numel() == 0:
            continue
        point = o[rays] + best_t[rays, None] * dirs[rays]
        if i < n_sph:
            normals[rays] = (point - scene.spheres[i, :3]) / scene.spheres[i, 3]
        else:
            k = i - n_sph
            rot = scene.boxes_rot[k]
            local = (point - scene.boxes_center[k]) @ rot / scene.boxes_half[k]
            axis = local.abs().argmax(-1)  # the face the hit point lies on
            local_n = F.one_hot(axis, 3).to(dirs.dtype) * local.gather(1, axis[:, None]).sign()
            normals[rays] = local_n @ rot.T
    return best_t, best_id, normals


def _camera_rays(cfg: RenderConfig, offsets: torch.Tensor) -> torch.Tensor:
    """Ray directions (z = 1) through pixel positions shifted by sub-pixel ``offsets`` (S, 2)."""
    ys, xs = torch.meshgrid(
        torch.arange(cfg.height, dtype=torch.float64), torch.arange(cfg.width, dtype=torch.float64), indexing="ij"
    )
    cx, cy = (cfg.width - 1) / 2, (cfg.height - 1) / 2
    u = xs[None] + offsets[:, 0, None, None]
    v = ys[None] + offsets[:, 1, None, None]
    return torch.stack([(u - cx) / cfg.focal, (v - cy) / cfg.focal, torch.ones_like(u)], -1).reshape(-1, 3)


def _shade(scene: Scene, cfg: RenderConfig, origin: torch.Tensor, dirs: torch.Tensor, projector_pos: torch.Tensor):
    """Radiance along rays: (active NIR, passive RGB)."""
    t, obj, normal = _intersect(scene, origin, dirs)
    t = torch.where(torch.isfinite(t), t, torch.full_like(t, 1e3))
    point = origin + t[:, None] * dirs
    # weak procedural texture, a function of the 3D point: identical in both views
    tex = scene.texture[obj]  # (N, 4, 4)
    waves = torch.sin((tex[..., :3] * point[:, None, :]).sum(-1) + tex[..., 3]).mean(-1)
    albedo = scene.albedo[obj] * (1.0 + 0.25 * waves[:, None])
    # projector: pattern lookup, Lambert, inverse square, and its own shadows
    to_proj = projector_pos - point
    dist = to_proj.norm(dim=-1)
    light_dir = to_proj / dist[:, None]
    cos = (normal * light_dir).sum(-1).clamp_min(0.0)
    rel = point - projector_pos
    fp = cfg.focal * cfg.pattern_scale / 1.13  # projector field of view ~13% wider than the cameras
    hp, wp = scene.pattern.shape[-2:]
    u = fp * rel[:, 0] / rel[:, 2] / (wp / 2)
    v = fp * rel[:, 1] / rel[:, 2] / (hp / 2)
    grid = torch.stack([u, v], -1).float().view(1, 1, -1, 2)
    lit = F.grid_sample(scene.pattern, grid, mode="bilinear", padding_mode="zeros", align_corners=False).view(-1)
    t_shadow, _, _ = _intersect(scene, projector_pos, -light_dir, need_normal=False)
    unshadowed = t_shadow >= dist * (1 - 1e-6) - 1e-6
    # inverse-square fall-off, exposed for the middle of the range (geometric mean)
    ref = cfg.focal * cfg.baseline / math.sqrt(cfg.min_disparity * cfg.max_disparity)
    power = 0.6 * (ref / dist) ** 2
    grey = albedo.mean(-1)
    radiance = grey * (cfg.ambient + power * cos * lit.to(grey.dtype) * unshadowed)
    # sensor response: linear at low light, saturating smoothly (close, bright surfaces)
    active = (1 - torch.exp(-2.0 * radiance)) / (1 - math.exp(-2.0))
    passive = albedo * (0.35 + 0.65 * (normal[:, 2].abs()[:, None]))
    return active, passive, t, unshadowed


def _finish(image: torch.Tensor, cfg: RenderConfig, g: torch.Generator) -> torch.Tensor:
    """Lens blur, shot and read noise, quantisation; (C, H, W) in [0, 1]."""
    image = _gaussian_blur(image[None].float(), cfg.blur_sigma)[0]
    noise = torch.randn(image.shape, generator=g) * (cfg.shot_noise * image.clamp_min(0) + cfg.read_noise**2).sqrt()
    levels = 2**cfg.bits - 1
    return ((image + noise).clamp(0, 1) * levels).round() / levels


def render_scene(seed: int, config: RenderConfig | None = None) -> dict[str, torch.Tensor]:
    """Render one random scene: both views, active and passive, with exact ground truth.

    Returns:
        ``left``, ``right`` (1, H, W) active NIR frames; ``left_rgb``, ``right_rgb``
        (3, H, W) passive frames; ``disparity``, ``disparity_right`` (1, H, W) float ground
        truth at pixel centres; ``occlusion`` and ``shadow`` (1, H, W) bool masks of the
        left view (occlusion: not visible from the right camera; shadow: not lit by the
        projector).

    Example:
        >>> cfg = RenderConfig(height=48, width=64, min_disparity=4, max_disparity=16, supersample=1)
        >>> out = render_scene(0, cfg)
        >>> out["left"].shape, out["disparity"].shape
        (torch.Size([1, 48, 64]), torch.Size([1, 48, 64]))
    """
    cfg = config or RenderConfig()
    scene = sample_scene(seed, cfg)
    g = torch.Generator().manual_seed(int(seed) + 7_777_777)
    s = cfg.supersample
    grid = (torch.arange(s, dtype=torch.float64) + 0.5) / s - 0.5
    offsets = torch.stack(torch.meshgrid(grid, grid, indexing="xy"), -1).view(-1, 2)
    # stratified jitter inside each sub-cell
    offsets = offsets + (torch.rand(offsets.shape, generator=g, dtype=torch.float64) - 0.5) / s
    dirs = _camera_rays(cfg, offsets)
    centre_dirs = _camera_rays(cfg, torch.zeros(1, 2, dtype=torch.float64))
    projector = torch.tensor(cfg.projector_offset, dtype=torch.float64)
    out: dict[str, torch.Tensor] = {}
    fb = cfg.focal * cfg.baseline
    scene32 = _as_dtype(scene, torch.float32)  # shading rays in float32; ground truth in float64
    for name, cam in (
        ("left", torch.zeros(3, dtype=torch.float64)),
        ("right", torch.tensor([cfg.baseline, 0.0, 0.0], dtype=torch.float64)),
    ):
        active, passive, _, _ = _shade(scene32, cfg, cam.float(), dirs.float(), projector.float())
        active = active.view(s * s, cfg.height, cfg.width).mean(0, keepdim=True)
        passive = passive.view(s * s, cfg.height, cfg.width, 3).mean(0).permute(2, 0, 1)
        out[name] = _finish(active, cfg, g)
        out[f"{name}_rgb"] = _finish(passive, cfg, g)
        t, _, _ = _intersect(scene, cam, centre_dirs, need_normal=False)
        depth = (t * centre_dirs[:, 2]).view(1, cfg.height, cfg.width)
        out["disparity" if name == "left" else "disparity_right"] = (fb / depth).float()
        if name == "left":
            point = cam + t[:, None] * centre_dirs
            right_cam = torch.tensor([cfg.baseline, 0.0, 0.0], dtype=torch.float64)
            to_right = right_cam - point
            dist = to_right.norm(dim=-1)
            t_r, _, _ = _intersect(scene, point, to_right / dist[:, None], need_normal=False)
            x_right = torch.arange(cfg.width).view(1, 1, -1) - out["disparity"]
            out["occlusion"] = ((t_r < dist * (1 - 1e-6)).view(1, cfg.height, cfg.width)) | (x_right < -0.5)
            to_proj = projector - point
            d_p = to_proj.norm(dim=-1)
            t_p, _, _ = _intersect(scene, point, to_proj / d_p[:, None], need_normal=False)
            out["shadow"] = (t_p < d_p * (1 - 1e-6)).view(1, cfg.height, cfg.width)
    return out


def write_split(
    output: str | Path,
    count: int,
    split: str = "training",
    seed_offset: int | None = None,
    config: RenderConfig | None = None,
    progress: bool = True,
) -> list[str]:
    """Render ``count`` scenes into the Active-Passive SimStereo layout under ``output/split``.

    Writes ``nirColormanaged/<name>_{left,right}.png`` (active), ``rgbColormanaged/...``
    (passive), ``pfmDisp/<name>_{left,right}.pfm`` and, beyond the real set's layout,
    ``masks/<name>_{occlusion,shadow}.png``. Seeds are disjoint per split (training from
    0, validation from 1,000,000, test from 2,000,000) unless ``seed_offset`` is given.
    Each scene is written to temporary names and renamed, so a killed run leaves no
    half-written scene behind.
    """
    from kstereo.data.io import write_image, write_pfm

    cfg = config or RenderConfig()
    offset = (
        seed_offset
        if seed_offset is not None
        else {"training": 0, "validation": 1_000_000, "test": 2_000_000}.get(split, 3_000_000)
    )
    root = Path(output) / split
    folders = {k: root / k for k in ("nirColormanaged", "rgbColormanaged", "pfmDisp", "masks")}
    for folder in folders.values():
        folder.mkdir(parents=True, exist_ok=True)
    names = []
    iterator = range(count)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc=f"rendering {split}", unit="scene")
    for i in iterator:
        seed = offset + i
        name = f"scene{seed:07d}_0"
        names.append(name)
        if (folders["pfmDisp"] / f"{name}_right.pfm").is_file():
            continue  # already complete (the right disparity is written last)
        views = render_scene(seed, cfg)
        tmp: list[tuple[Path, Path]] = []

        def target(folder: str, file: str, tmp: list[tuple[Path, Path]] = tmp) -> Path:
            path = folders[folder] / file
            tmp.append((path.with_name("tmp_" + path.name), path))
            return tmp[-1][0]

        for side in ("left", "right"):
            write_image(target("nirColormanaged", f"{name}_{side}.png"), views[side][0].numpy(), cfg.bits)
            write_image(
                target("rgbColormanaged", f"{name}_{side}.png"), views[f"{side}_rgb"].permute(1, 2, 0).numpy(), cfg.bits
            )
        write_image(target("masks", f"{name}_occlusion.png"), views["occlusion"][0].numpy().astype(np.float32))
        write_image(target("masks", f"{name}_shadow.png"), views["shadow"][0].numpy().astype(np.float32))
        write_pfm(target("pfmDisp", f"{name}_left.pfm"), views["disparity"][0].numpy())
        write_pfm(target("pfmDisp", f"{name}_right.pfm"), views["disparity_right"][0].numpy())
        for src, dst in tmp:
            src.replace(dst)
    return names


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Render active-stereo scenes in the Active-Passive SimStereo layout.")
    parser.add_argument("--output", required=True, help="dataset root")
    parser.add_argument("--count", type=int, required=True, help="number of scenes")
    parser.add_argument("--split", default="training", help="training, validation or test")
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--bits", type=int, default=8, choices=(8, 16))
    parser.add_argument("--seed-offset", type=int, default=None)
    args = parser.parse_args(argv)
    if args.count < 1:
        parser.error(f"--count must be at least 1, got {args.count}")
    cfg = RenderConfig(height=args.height, width=args.width, bits=args.bits)
    write_split(args.output, args.count, args.split, args.seed_offset, cfg)


if __name__ == "__main__":
    main()
