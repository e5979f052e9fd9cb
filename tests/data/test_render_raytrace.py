import math

import torch

from kstereo.data.render import RenderConfig, sample_scene
from kstereo.data.render.raytrace import camera_rays, intersect, ray_box, ray_cylinder, ray_sphere

F64 = torch.float64


def test_ray_sphere_hits_front_and_misses():
    o = torch.zeros(2, 3, dtype=F64)
    d = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], dtype=F64)
    t = ray_sphere(o, d, torch.tensor([0.0, 0.0, 5.0], dtype=F64), torch.tensor(1.0, dtype=F64))
    assert math.isclose(float(t[0]), 4.0) and math.isinf(float(t[1]))


def test_ray_box_from_outside_and_inside():
    eye = torch.eye(3, dtype=F64)
    half = torch.tensor([1.0, 1.0, 1.0], dtype=F64)
    d = torch.tensor([[0.0, 0.0, 1.0]], dtype=F64)
    t, axis = ray_box(torch.zeros(1, 3, dtype=F64), d, torch.tensor([0.0, 0.0, 5.0], dtype=F64), eye, half)
    assert math.isclose(float(t[0]), 4.0) and int(axis[0]) == 2
    t, _ = ray_box(torch.zeros(1, 3, dtype=F64), d, torch.zeros(3, dtype=F64), eye, half)
    assert math.isclose(float(t[0]), 1.0)  # inside: the exit


def test_intersect_agrees_with_and_without_a_shared_origin():
    cfg = RenderConfig(height=24, width=32, focal=30.0, min_disparity=2, max_disparity=8)
    scene = sample_scene(4, cfg)
    dirs = camera_rays(cfg, torch.zeros(1, 2, dtype=F64))
    t1, id1, n1 = intersect(scene, torch.zeros(3, dtype=F64), dirs)
    t2, id2, n2 = intersect(scene, torch.zeros(dirs.shape[0], 3, dtype=F64), dirs)
    assert torch.equal(id1, id2)
    torch.testing.assert_close(t1, t2)
    torch.testing.assert_close(n1, n2)
    torch.testing.assert_close(n1.norm(dim=-1), torch.ones_like(t1))
    assert (n1 * dirs).sum(-1).max() <= 1e-9  # normals face the camera


def test_camera_rays_centre_and_offsets():
    cfg = RenderConfig(height=5, width=7, focal=10.0)
    rays = camera_rays(cfg, torch.tensor([[0.0, 0.0], [0.5, -0.5]], dtype=F64)).view(2, 5, 7, 3)
    assert torch.equal(rays[0, 2, 3], torch.tensor([0.0, 0.0, 1.0], dtype=F64))
    torch.testing.assert_close(rays[1, 2, 3], torch.tensor([0.05, -0.05, 1.0], dtype=F64))


def test_ray_cylinder_side_caps_and_miss():
    pole = torch.tensor([0.0, 0.0, 5.0, 0.0, 1.0, 0.0, 0.5, 1.0], dtype=F64)  # upright, radius 0.5, 2 m long
    o = torch.tensor([[0.0, 0.0, 0.0], [0.0, 3.0, 5.0], [0.0, 1.5, 0.0], [0.0, 0.0, 5.0]], dtype=F64)
    d = torch.tensor([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], dtype=F64)
    t = ray_cylinder(o, d, pole)
    assert math.isclose(float(t[0]), 4.5)  # the side
    assert math.isclose(float(t[1]), 2.0)  # the top cap
    assert math.isinf(float(t[2]))  # above the top
    assert math.isclose(float(t[3]), 0.5)  # from inside: the exit


def test_thin_structures_are_hit_with_outward_normals():
    cfg = RenderConfig(height=48, width=64, focal=58.0, min_disparity=2, max_disparity=15, objects=(0, 0))
    cfg = RenderConfig(**{**cfg.__dict__, "thin_objects": (3, 3), "slanted_objects": (1, 1)})
    scene = sample_scene(1, cfg)
    dirs = camera_rays(cfg, torch.zeros(1, 2, dtype=F64))
    t, obj, normal = intersect(scene, torch.zeros(3, dtype=F64), dirs)
    n_box = scene.boxes_half.shape[0]
    assert (obj > 0).any()
    assert (normal * dirs).sum(-1).max() <= 1e-9  # visible faces face the camera
    cyl = obj > n_box
    if cyl.any():  # hit points lie on the cylinders' surface
        k = obj[cyl] - 1 - n_box
        c = scene.cylinders[k]
        local = t[cyl, None] * dirs[cyl] - c[:, :3]
        radial = local - (local * c[:, 3:6]).sum(-1, keepdim=True) * c[:, 3:6]
        on_side = (radial.norm(dim=-1) - c[:, 6]).abs() < 1e-6
        assert on_side.float().mean() > 0.5
