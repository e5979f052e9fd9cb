from dataclasses import replace

import pytest
import torch

from kstereo.data.render import (
    PROFILE_NAMES,
    PROFILE_SEED_STRIDE,
    PROFILES,
    SPLIT_SEEDS,
    DomainRanges,
    RenderConfig,
    get_profile,
    profile_pairs,
    profile_seed,
    render_scene,
    sample_scene,
    scaled_config,
)
from kstereo.data.render.textures import HELD_OUT_PHOTOS, TEXTURE_KINDS, TRAINING_PHOTOS

TINY = scaled_config(48, 64, supersample=1)
SMALL = scaled_config(96, 128, supersample=1)


@pytest.mark.parametrize("profile", PROFILE_NAMES)
def test_profiles_are_deterministic_per_seed(profile):
    seed = profile_seed(profile, "test", 1)
    a, b = render_scene(seed, TINY, profile=profile), render_scene(seed, TINY, profile=profile)
    assert list(a) == list(b)
    for key in a:
        assert torch.equal(a[key], b[key]), key
    assert get_profile(profile).sample(seed, TINY) == get_profile(profile).sample(seed, TINY)
    assert not torch.equal(render_scene(seed + 1, TINY, profile=profile)["left"], a["left"])


def test_active_is_the_default_setting():
    assert PROFILES["active"].sample(5, TINY) is TINY
    assert PROFILES["active"].sample(5) == RenderConfig()
    a, b = render_scene(5, TINY), render_scene(5, TINY, profile="active")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_seed_blocks_are_disjoint():
    seeds = {
        (p, s): {profile_seed(p, s, 0), profile_seed(p, s, PROFILE_SEED_STRIDE - 1)}
        for p in PROFILE_NAMES
        for s in SPLIT_SEEDS
    }
    ranges = sorted((min(v), max(v)) for v in seeds.values())
    assert all(hi < lo for (_, hi), (lo, _) in zip(ranges, ranges[1:], strict=False))
    assert profile_seed("active", "training") == 0 and profile_seed("active", "test") == 2_000_000
    assert max(profile_seed(p, "training", PROFILE_SEED_STRIDE - 1) for p in PROFILE_NAMES) < SPLIT_SEEDS["validation"]


def test_training_never_sees_the_evaluation_photos():
    assert not set(TRAINING_PHOTOS) & set(HELD_OUT_PHOTOS)
    assert set(PROFILES["randomised"].photos) == set(TRAINING_PHOTOS)
    for name in ("ambient", "passive"):
        assert set(PROFILES[name].photos) <= set(HELD_OUT_PHOTOS)


def test_bad_names_and_ranges_fail_clearly():
    with pytest.raises(ValueError, match="unknown render profile 'sunny'; known: active, sparse"):
        get_profile("sunny")
    with pytest.raises(ValueError, match="unknown render profile"):
        render_scene(0, TINY, profile="sunny")
    with pytest.raises(ValueError, match=r"DomainRanges 'x': .*blur_sigma=\(2.0, 1.0\).*pattern_kinds=\('dots',\)"):
        DomainRanges("x", blur_sigma=(2.0, 1.0), pattern_kinds=("dots",))
    with pytest.raises(ValueError, match=r"textures=.*marble"):
        DomainRanges("x", textures=(("marble", 1.0),))
    with pytest.raises(ValueError, match="photos.*eagle"):
        DomainRanges("x", photos=("eagle",))
    with pytest.raises(ValueError, match="projector_off=1.5 is not a probability"):
        DomainRanges("x", projector_off=1.5)
    with pytest.raises(ValueError, match="unknown split 'train'"):
        profile_seed("active", "train")
    with pytest.raises(ValueError, match=r"RenderConfig: bits=10 .*; pattern_kind='dots'"):
        RenderConfig(bits=10, pattern_kind="dots")
    with pytest.raises(ValueError, match="photos is empty"):
        RenderConfig(textures=(("photo", 1.0),))


def test_randomised_covers_the_ranges():
    configs = [PROFILES["randomised"].sample(profile_seed("randomised", "training", i)) for i in range(60)]
    assert {c.bits for c in configs} == {8, 12, 16}
    assert {c.pattern_kind for c in configs} == {"random", "jittered", "grid"}
    assert any(c.projector_power == 0 for c in configs) and any(c.projector_power > 0.5 for c in configs)
    assert min(c.ambient for c in configs) < 0.01 and max(c.ambient for c in configs) > 0.5
    assert min(c.dot_density for c in configs) < 0.1 and max(c.dot_density for c in configs) > 0.4
    assert min(c.blur_sigma for c in configs) < 0.2 and max(c.blur_sigma for c in configs) > 1.3
    noise = [c.read_noise / RenderConfig().read_noise for c in configs]
    assert min(noise) < 0.7 and max(noise) > 3.0


def _stats(profile: str, seeds: range, **changes) -> list[dict]:
    out = []
    for i in seeds:
        seed = profile_seed(profile, "test", i)
        cfg = replace(get_profile(profile).sample(seed, SMALL), **changes)
        out.append(render_scene(seed, cfg))
    return out


def _mean(frames: list[dict], fn) -> float:
    return sum(fn(f) for f in frames) / len(frames)


@pytest.mark.slow  # renders scenes with and without the projector
def test_passive_has_no_dot_pattern():
    seed = profile_seed("passive", "test", 0)
    cfg = PROFILES["passive"].sample(seed, SMALL)
    assert cfg.projector_power == 0
    plain = render_scene(seed, cfg)["left"]
    # the projector's pattern plays no part: another density or layout gives the same frames
    assert torch.equal(plain, render_scene(seed, replace(cfg, dot_density=0.05, pattern_kind="grid"))["left"])
    lit = render_scene(seed, replace(cfg, projector_power=0.6))["left"]  # the same scene, projector on
    assert float((lit - plain).abs().mean()) > 0.02


@pytest.mark.slow  # renders six scenes
def test_sparse_lights_fewer_pixels():
    def lit_share(frames):  # no ambient light, no noise: what the dots light
        return _mean(frames, lambda f: float((f["left"] > 0.3 * f["left"].max()).float().mean()))

    dark = {"ambient": 0.0, "shot_noise": 0.0, "read_noise": 0.0}
    active, sparse = lit_share(_stats("active", range(3), **dark)), lit_share(_stats("sparse", range(3), **dark))
    assert sparse < 0.7 * active, (sparse, active)


def _relative_noise(profile: str) -> tuple[float, float]:
    noisy = _stats(profile, range(2))
    clean = _stats(profile, range(2), shot_noise=0.0, read_noise=0.0)
    mean = _mean(clean, lambda f: float(f["left"].mean()))
    noise = sum(float((n["left"] - c["left"]).std()) for n, c in zip(noisy, clean, strict=True)) / 2
    return mean, noise / mean


@pytest.mark.slow  # renders eight scenes
def test_lowlight_is_darker_and_noisier():
    mean_active, noise_active = _relative_noise("active")
    mean_low, noise_low = _relative_noise("lowlight")
    assert mean_low < 0.8 * mean_active, (mean_low, mean_active)
    assert noise_low > 2 * noise_active, (noise_low, noise_active)


@pytest.mark.slow  # renders eight scenes
def test_ambient_washes_out_the_dots():
    def modulation(profile):  # the projector's share of the frame
        on = _stats(profile, range(2), shot_noise=0.0, read_noise=0.0)
        off = _stats(profile, range(2), shot_noise=0.0, read_noise=0.0, projector_power=0.0)
        pairs = zip(on, off, strict=True)
        return sum(float((a["left"] - b["left"]).abs().mean() / a["left"].mean()) for a, b in pairs) / 2

    assert modulation("ambient") < 0.6 * modulation("active")
    assert _mean(_stats("ambient", range(2)), lambda f: float(f["left"].mean())) > _mean(
        _stats("active", range(2)), lambda f: float(f["left"].mean())
    )


def test_profiles_texture_their_objects():
    kinds = set()
    for i in range(4):
        scene = sample_scene(profile_seed("passive", "test", i), PROFILES["passive"].sample(i, SMALL))
        kinds |= {TEXTURE_KINDS[int(k)] for k in scene.textures.kind}
    assert {"photo", "stripes", "checker", "bricks"} <= kinds


def _warp_error(out: dict, shift: float) -> float:
    """Mean |left - right(x - d - shift)| on visible pixels away from depth edges."""
    left, right, d = out["left"][0].double(), out["right"][0].double(), out["disparity"][0].double()
    h, w = left.shape
    x = torch.arange(w, dtype=torch.float64).expand(h, w) - d - shift
    lo = x.floor().long().clamp(0, w - 2)
    frac = (x - lo).clamp(0, 1)
    warped = right.gather(1, lo) * (1 - frac) + right.gather(1, lo + 1) * frac
    edges = torch.zeros_like(left, dtype=torch.bool)
    grad = (d[:, 1:] - d[:, :-1]).abs() > 0.5
    edges[:, 1:] |= grad
    edges[:, :-1] |= grad
    edges = torch.nn.functional.max_pool2d(edges[None, None].float(), 5, 1, 2)[0, 0].bool()
    ok = ~out["occlusion"][0] & ~edges & (x >= 1) & (x <= w - 2)
    return float((left - warped).abs()[ok].mean())


@pytest.mark.parametrize("profile", ["passive", "ambient"])
def test_textures_match_between_views(profile):
    """Texture is a function of the surface point: the right view warped by the ground truth matches."""
    for i in range(2):
        seed = profile_seed(profile, "test", i)
        cfg = replace(get_profile(profile).sample(seed, scaled_config(96, 128)), shot_noise=0.0, read_noise=0.0)
        out = render_scene(seed, cfg)
        right, wrong = _warp_error(out, 0.0), _warp_error(out, 2.0)
        assert right < 0.35 * wrong and right < 0.02, (seed, right, wrong)


@pytest.mark.parametrize("bits", [8, 12, 16])
def test_bit_depths_quantise_to_their_levels(bits):
    out = render_scene(2, replace(TINY, bits=bits))
    levels = 2**bits - 1
    for key in ("left", "right", "left_rgb"):
        scaled = out[key].double() * levels
        assert float((scaled - scaled.round()).abs().max()) < 0.01, key  # float32 holds 16-bit levels to ~0.004
    distinct = out["left"].unique().numel()
    assert distinct <= 256 if bits == 8 else distinct > 256


def test_thin_and_slanted_structures():
    cfg = replace(SMALL, thin_objects=(4, 4), slanted_objects=(2, 2), objects=(0, 0))
    scene = sample_scene(3, cfg)
    n_poles = scene.cylinders.shape[0]
    assert n_poles + scene.boxes_half.shape[0] == 6 and scene.albedo.shape[0] == 7
    slab_normals = scene.boxes_rot[-2:, :, 2]  # the slabs' thin axes
    slant = torch.rad2deg(torch.arccos(slab_normals[:, 2].abs()))
    assert ((slant > 59) & (slant < 83)).all(), slant
    thin = scene.boxes_half[: 4 - n_poles].min(-1).values / scene.boxes_center[: 4 - n_poles, 2] * cfg.focal
    assert (thin <= 2.5).all() and (scene.cylinders[:, 6] / scene.cylinders[:, 2] * cfg.focal <= 3.0).all()
    out = render_scene(3, cfg)
    assert torch.isfinite(out["disparity"]).all() and float(out["disparity"].max()) < 1.2 * cfg.max_disparity


def _grille_scene(seed: int):
    cfg = replace(SMALL, grilles=(1, 1), objects=(0, 0))
    return cfg, sample_scene(seed, cfg)


def test_grilles_are_dense_thin_bars():
    kinds = set()
    for seed in range(12):
        cfg, scene = _grille_scene(seed)
        n = scene.boxes_half.shape[0]
        assert n >= 2 and scene.albedo.shape[0] == 1 + n and scene.texture.shape[0] == 1 + n
        assert (scene.albedo == scene.albedo[1]).all(-1)[1:].all()  # one albedo for the grille's bars
        px = scene.boxes_center[:, 2] / cfg.focal
        width = 2 * scene.boxes_half[:, 0] / px
        assert ((width > 0.5) & (width < 3.1)).all(), width
        along = scene.boxes_rot[:, :, 1]  # each bar's long axis in the world
        parallel = (along @ along[0]).abs().min() > 1 - 1e-9
        if parallel:  # a fence: neighbouring bars 2.1-11 px apart, centre to centre
            gaps = (scene.boxes_center[1:] - scene.boxes_center[:-1]).norm(dim=-1) / px[1:]
            assert ((gaps > 2.0) & (gaps < 11.1)).all(), gaps
            kinds.add("fence")
        else:  # a wheel: every spoke's inner end at the hub
            inner = scene.boxes_center - along * scene.boxes_half[:, 1:2]
            assert torch.allclose(inner, inner[0].expand_as(inner), atol=1e-9)
            kinds.add("wheel")
    assert kinds == {"fence", "wheel"}


def test_grilles_render_within_the_range():
    cfg = replace(SMALL, grilles=(2, 2), objects=(0, 0))
    out = render_scene(4, cfg)
    assert torch.isfinite(out["disparity"]).all() and float(out["disparity"].max()) < 1.2 * cfg.max_disparity
    assert float(out["disparity"].max()) > float(render_scene(4, replace(cfg, grilles=(0, 0)))["disparity"].max())


def test_no_grilles_leave_the_scenes_as_they_were():
    """The grilles draw from a generator of their own: without them every other draw is unchanged."""
    plain = sample_scene(6, replace(SMALL, thin_objects=(2, 2)))
    cfg = replace(SMALL, thin_objects=(2, 2), grilles=(1, 1))
    with_grille = sample_scene(6, cfg)
    n = plain.boxes_half.shape[0]
    assert torch.equal(with_grille.boxes_half[:n], plain.boxes_half) and torch.equal(with_grille.plane, plain.plane)
    assert torch.equal(with_grille.cylinders, plain.cylinders)
    first_cylinder = 1 + plain.spheres.shape[0] + n
    extra = with_grille.boxes_half.shape[0] - n
    assert torch.equal(with_grille.albedo[first_cylinder + extra :], plain.albedo[first_cylinder:])
    grilled = replace(PROFILES["randomised"], grilles=(1, 2)).sample(profile_seed("randomised", "training", 0))
    assert grilled.grilles == (1, 2) and PROFILES["randomised"].sample(0).grilles == (0, 0)
    with pytest.raises(ValueError, match="grilles"):
        RenderConfig(grilles=(3, 1))


def test_profile_pairs():
    pairs = list(profile_pairs("sparse", 2, height=24, width=32))
    assert [p["name"] for p in pairs] == ["sparse_2100000", "sparse_2100001"]
    assert pairs[0]["left"].shape == pairs[0]["disparity"].shape == pairs[0]["occlusion"].shape == (1, 24, 32)
    assert pairs[0]["mask"] is None and pairs[0]["scale"] == 1.0
    with pytest.raises(ValueError, match="unknown render profile"):
        next(profile_pairs("sunny", 1, 24, 32))


@pytest.mark.slow
@pytest.mark.parametrize("profile", ["passive", "randomised"])
def test_sub_pixel_ground_truth_on_textures(profile):
    """Sub-pixel estimates on well-matched visible pixels: near-zero mean signed error (no bias)."""
    from kstereo.matching import HierarchicalZNCCMatcher
    from kstereo.matching.subpixel import image_interpolation

    errors = []
    for i in range(3):
        seed = profile_seed(profile, "test", i)
        out = render_scene(seed, scaled_config(120, 160), profile=profile)
        left, right = out["left"][None], out["right"][None]
        match = HierarchicalZNCCMatcher(48, window=7, levels=2, radius=2)(left, right)
        err = (image_interpolation(left, right, match.disparity, window=7) - out["disparity"][None])[0, 0]
        good = ~out["occlusion"][0] & (err.abs() < 0.5) & (match.cost_volume[0, 2] > 0.9)
        good[:8], good[-8:], good[:, :56], good[:, -8:] = False, False, False, False
        errors.append(err[good])
    err = torch.cat(errors)
    assert err.numel() > 1500
    assert abs(float(err.mean())) < 0.03, (float(err.mean()), err.numel())
