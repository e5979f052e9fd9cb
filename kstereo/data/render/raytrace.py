"""Ray casting: camera rays and the nearest hit of rays with the scene's plane, spheres and boxes."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from kstereo.data.render.config import RenderConfig
from kstereo.data.render.scene import Scene

__all__ = ["camera_rays", "intersect", "ray_box", "ray_cylinder", "ray_sphere"]


def ray_sphere(o: torch.Tensor, dirs: torch.Tensor, centre: torch.Tensor, radius: torch.Tensor) -> torch.Tensor:
    """Nearest positive hit distance of each ray with a sphere (inf on a miss).

    Example:
        >>> ray_sphere(torch.zeros(1, 3), torch.tensor([[0.0, 0.0, 1.0]]), torch.tensor([0.0, 0.0, 5.0]), 1.0)
        tensor([4.])
    """
    oc = o - centre
    b = (dirs * oc).sum(-1)
    a = (dirs * dirs).sum(-1)
    c = (oc * oc).sum(-1) - radius**2
    disc = b * b - a * c
    root = disc.clamp_min(0).sqrt()
    t0, t1 = (-b - root) / a, (-b + root) / a
    t = torch.where(t0 > 1e-6, t0, t1)
    return torch.where((disc >= 0) & (t > 1e-6), t, torch.full_like(t, math.inf))


def ray_box(o: torch.Tensor, dirs: torch.Tensor, centre, rot, half) -> tuple[torch.Tensor, torch.Tensor]:
    """Slab test in the box frame: hit distance (inf on a miss) and entry axis.

    Example:
        >>> t, axis = ray_box(torch.zeros(1, 3), torch.tensor([[0.0, 0.0, 1.0]]), torch.tensor([0.0, 0.0, 5.0]),
        ...                   torch.eye(3), torch.ones(3))
        >>> t, axis
        (tensor([4.]), tensor([2]))
    """
    lo = (o - centre) @ rot
    ld = dirs @ rot
    ld = torch.where(ld.abs() < 1e-12, torch.full_like(ld, 1e-12), ld)
    ta, tb = (-half - lo) / ld, (half - lo) / ld
    t_in, axis = torch.minimum(ta, tb).max(-1)
    t_out = torch.maximum(ta, tb).min(-1).values
    t = torch.where(t_in > 1e-6, t_in, t_out)
    return torch.where((t_out >= t_in) & (t > 1e-6), t, torch.full_like(t, math.inf)), axis


def ray_cylinder(o: torch.Tensor, dirs: torch.Tensor, cylinder: torch.Tensor) -> torch.Tensor:
    """Nearest positive hit distance of each ray with a capped cylinder (inf on a miss).

    ``cylinder`` (8,): centre (3), unit axis (3), radius, half length.

    Example:
        >>> pole = torch.tensor([0.0, 0.0, 5.0, 0.0, 1.0, 0.0, 0.5, 2.0])
        >>> ray_cylinder(torch.zeros(2, 3), torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]), pole)
        tensor([4.5000,    inf])
    """
    centre, axis, radius, half = cylinder[:3], cylinder[3:6], cylinder[6], cylinder[7]
    oc = o - centre
    da, oa = dirs @ axis, oc @ axis
    dp, op = dirs - da[:, None] * axis, oc - oa[:, None] * axis
    a = (dp * dp).sum(-1).clamp_min(1e-18)
    b = (op * dp).sum(-1)
    disc = b * b - a * ((op * op).sum(-1) - radius**2)
    root = disc.clamp_min(0).sqrt()
    inf = torch.full_like(b, math.inf)
    best = inf
    for t in ((-b - root) / a, (-b + root) / a):  # the side: within the caps
        ok = (disc >= 0) & (t > 1e-6) & ((oa + t * da).abs() <= half)
        best = torch.minimum(best, torch.where(ok, t, inf))
    da_safe = torch.where(da.abs() < 1e-12, torch.full_like(da, 1e-12), da)
    for cap in (half, -half):  # the caps: within the radius
        t = (cap - oa) / da_safe
        rim = op + t[:, None] * dp
        ok = (t > 1e-6) & ((rim * rim).sum(-1) <= radius**2)
        best = torch.minimum(best, torch.where(ok, t, inf))
    return best


def _bounds(scene: Scene) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Bounding sphere (centre, radius) of every object, in object-id order (plane excluded)."""
    return (
        [(sph[:3], sph[3]) for sph in scene.spheres]
        + [(c, h.norm()) for c, h in zip(scene.boxes_center, scene.boxes_half, strict=True)]
        + [(cyl[:3], torch.hypot(cyl[6], cyl[7])) for cyl in scene.cylinders]
    )


def _hit(scene: Scene, i: int, o: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """Hit distance of rays with object ``1 + i`` (sphere, box or cylinder)."""
    n_sph, n_box = scene.spheres.shape[0], scene.boxes_half.shape[0]
    if i < n_sph:
        return ray_sphere(o, dirs, scene.spheres[i, :3], scene.spheres[i, 3])
    k = i - n_sph
    if k < n_box:
        return ray_box(o, dirs, scene.boxes_center[k], scene.boxes_rot[k], scene.boxes_half[k])[0]
    return ray_cylinder(o, dirs, scene.cylinders[k - n_box])


def _candidates(origin, o, dirs, dir_sq, centre, radius) -> torch.Tensor:
    """Indices of the rays that pass an object's bounding sphere (a cheap cull)."""
    if origin.dim() == 1:  # one origin: one matrix-vector product per object
        oc = origin - centre
        b = dirs @ oc
        c = (oc * oc).sum() - (radius * 1.0001) ** 2
        return ((b * b - dir_sq * c >= 0) & ((b < 0) | (c < 0))).nonzero().squeeze(1)
    return torch.isfinite(ray_sphere(o, dirs, centre, radius * 1.0001)).nonzero().squeeze(1)


def _cylinder_normal(cylinder: torch.Tensor, point: torch.Tensor) -> torch.Tensor:
    """Outward normal of a capped cylinder at surface points: the side's or a cap's, whichever is nearer."""
    centre, axis, radius, half = cylinder[:3], cylinder[3:6], cylinder[6], cylinder[7]
    local = point - centre
    along = local @ axis
    radial = local - along[:, None] * axis
    dist = radial.norm(dim=-1)
    on_cap = ((along.abs() - half).abs() < (dist - radius).abs())[:, None]
    return torch.where(on_cap, along.sign()[:, None] * axis, radial / dist.clamp_min(1e-12)[:, None])


def _normals(scene: Scene, o, dirs, best_t, best_id, plane_normal, denom) -> torch.Tensor:
    """Surface normal at each ray's final hit (the plane's faces the ray)."""
    n = dirs.shape[0]
    n_sph, n_box = scene.spheres.shape[0], scene.boxes_half.shape[0]
    normals = plane_normal.expand(n, 3) * -denom.sign()[:, None]
    normals = normals.clone()
    for i in range(n_sph + n_box + scene.cylinders.shape[0]):
        rays = (best_id == 1 + i).nonzero().squeeze(1)
        if rays.numel() == 0:
            continue
        point = o[rays] + best_t[rays, None] * dirs[rays]
        if i < n_sph:
            normals[rays] = (point - scene.spheres[i, :3]) / scene.spheres[i, 3]
        elif i >= n_sph + n_box:
            normals[rays] = _cylinder_normal(scene.cylinders[i - n_sph - n_box], point)
        else:
            k = i - n_sph
            rot = scene.boxes_rot[k]
            local = (point - scene.boxes_center[k]) @ rot / scene.boxes_half[k]
            axis = local.abs().argmax(-1)  # the face the hit point lies on
            local_n = F.one_hot(axis, 3).to(dirs.dtype) * local.gather(1, axis[:, None]).sign()
            normals[rays] = local_n @ rot.T
    return normals


def intersect(
    scene: Scene, origin: torch.Tensor, dirs: torch.Tensor, need_normal: bool = True
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Nearest hit of rays ``origin + t * dirs`` (N, 3): distance t, object id, normal.

    Each object is tested only on the rays that pass its bounding sphere, and normals are
    computed once, for the final hit. Object ids: 0 the plane, then spheres, boxes, cylinders.

    Example:
        >>> from kstereo.data.render.scene import sample_scene
        >>> scene = sample_scene(0, RenderConfig(height=48, width=64))
        >>> ray = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
        >>> t, obj, normal = intersect(scene, torch.zeros(3, dtype=torch.float64), ray)
        >>> bool(t[0] > 0), normal.shape
        (True, torch.Size([1, 3]))
    """
    n = dirs.shape[0]
    o = origin.expand_as(dirs) if origin.dim() == 1 else origin
    normal, offset = scene.plane[:3], scene.plane[3]
    denom = dirs @ normal
    t = (offset - o @ normal) / torch.where(denom.abs() > 1e-12, denom, torch.full_like(denom, 1e-12))
    best_t = torch.where(t > 1e-6, t, torch.full_like(t, math.inf))
    best_id = torch.zeros(n, dtype=torch.long)
    dir_sq = (dirs * dirs).sum(-1)
    for i, (centre, radius) in enumerate(_bounds(scene)):
        cand = _candidates(origin, o, dirs, dir_sq, centre, radius)
        if cand.numel() == 0:
            continue
        t = _hit(scene, i, o[cand], dirs[cand])
        closer = t < best_t[cand]
        sel = cand[closer]
        best_t[sel] = t[closer]
        best_id[sel] = 1 + i
    if not need_normal:
        return best_t, best_id, None
    return best_t, best_id, _normals(scene, o, dirs, best_t, best_id, normal, denom)


def camera_rays(cfg: RenderConfig, offsets: torch.Tensor) -> torch.Tensor:
    """Ray directions (z = 1) through pixel positions shifted by sub-pixel ``offsets`` (S, 2).

    Example:
        >>> camera_rays(RenderConfig(height=4, width=6), torch.zeros(1, 2, dtype=torch.float64)).shape
        torch.Size([24, 3])
    """
    ys, xs = torch.meshgrid(
        torch.arange(cfg.height, dtype=torch.float64), torch.arange(cfg.width, dtype=torch.float64), indexing="ij"
    )
    cx, cy = (cfg.width - 1) / 2, (cfg.height - 1) / 2
    u = xs[None] + offsets[:, 0, None, None]
    v = ys[None] + offsets[:, 1, None, None]
    return torch.stack([(u - cx) / cfg.focal, (v - cy) / cfg.focal, torch.ones_like(u)], -1).reshape(-1, 3)
