import torch

from kstereo.data.render import RenderConfig, sample_scene

CFG = RenderConfig(height=48, width=64, focal=58.0, min_disparity=2, max_disparity=15)


def test_scene_is_deterministic_and_sized():
    a, b = sample_scene(7, CFG), sample_scene(7, CFG)
    for key in ("plane", "spheres", "boxes_center", "boxes_rot", "boxes_half", "albedo", "texture", "pattern"):
        assert torch.equal(getattr(a, key), getattr(b, key)), key
    n = 1 + a.spheres.shape[0] + a.boxes_half.shape[0]
    assert CFG.objects[0] <= n - 1 <= CFG.objects[1]
    assert a.albedo.shape == (n, 3) and a.texture.shape == (n, 4, 4)
    assert a.pattern.shape == (1, 1, int(48 * CFG.pattern_scale), int(64 * CFG.pattern_scale))
    assert float(a.pattern.max()) == 1.0
    rot = a.boxes_rot
    torch.testing.assert_close(rot @ rot.transpose(1, 2), torch.eye(3, dtype=rot.dtype).expand_as(rot))
    assert not torch.equal(sample_scene(8, CFG).plane, a.plane)


def test_dot_density_sets_the_lit_share():
    sparse = sample_scene(0, RenderConfig(dot_density=0.05, height=96, width=128)).pattern
    dense = sample_scene(0, RenderConfig(dot_density=0.5, height=96, width=128)).pattern
    assert float((sparse > 0.3).float().mean()) < float((dense > 0.3).float().mean())


def test_steep_background_planes_stay_in_the_disparity_range():
    from kstereo.data.render import render_scene

    cfg = RenderConfig(height=24, width=32, focal=29.0, min_disparity=2, max_disparity=8, objects=(0, 0))
    cfg = RenderConfig(**{**cfg.__dict__, "plane_tilt": 1.2, "supersample": 1})
    top = max(float(render_scene(seed, cfg)["disparity"].max()) for seed in range(8))
    assert top <= cfg.max_disparity * 1.001, top


def test_dark_surfaces_and_the_ambient_direction():
    dark = sample_scene(2, RenderConfig(**{**CFG.__dict__, "dark_share": 1.0}))
    assert float(dark.albedo.max()) <= 0.2 * 0.95 + 1e-9 and dark.sun is None
    lit = sample_scene(2, RenderConfig(**{**CFG.__dict__, "ambient_shading": 0.5}))
    assert abs(float(lit.sun.norm()) - 1) < 1e-9 and float(lit.sun[2]) < 0  # from the camera's side
    assert torch.equal(lit.albedo, sample_scene(2, CFG).albedo)  # its own generator: nothing else moves
