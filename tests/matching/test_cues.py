import pytest
import torch
import torch.nn.functional as F

from kstereo.data.render import RenderConfig, render_scene
from kstereo.matching import HierarchicalZNCCMatcher, zncc_cost_volume
from kstereo.matching import lookalike as lookalike_module
from kstereo.matching.cues import (
    CUE_NAMES,
    ConfidenceCues,
    confidence_cues,
    lookalike_disagreement,
    peak_margin,
    window_moments,
)

SMALL = RenderConfig(height=64, width=96, focal=87.0, min_disparity=4, max_disparity=20, supersample=1)


@pytest.fixture(scope="module")
def scene():
    return render_scene(3, SMALL)


class TestConfidenceCues:
    def test_smoke(self, scene):
        left, right = scene["left"][None], scene["right"][None]
        match, cues = HierarchicalZNCCMatcher(24, levels=2).match_with_cues(left, right)
        assert cues.shape == (1, len(CUE_NAMES), 64, 96) and torch.isfinite(cues).all()

    @pytest.mark.parametrize("backend", ["numba", "torch"])
    def test_matcher_equals_function(self, scene, backend):
        left, right = scene["left"][None], scene["right"][None]
        matcher = HierarchicalZNCCMatcher(24, levels=2, backend=backend)
        match, cues = matcher.match_with_cues(left, right)
        reference = ConfidenceCues.like(matcher)(left, right, match.disparity)
        # the numba kernel sums in float64, the reference in float32
        torch.testing.assert_close(cues, reference, atol=1e-3, rtol=0)
        assert torch.equal(match.disparity, matcher(left, right).disparity)  # the match is unchanged

    def test_gain_and_offset_do_not_matter(self):
        # every window textured: ZNCC's absolute textureless floor plays no part
        left = torch.rand(1, 1, 48, 80)
        right = torch.roll(left, -5, dims=-1)
        d = HierarchicalZNCCMatcher(24, levels=2)(left, right).disparity
        a = confidence_cues(left, right, d, 24, levels=2)
        b = confidence_cues(0.3 * left + 0.5, 0.3 * right + 0.5, d, 24, levels=2)
        torch.testing.assert_close(a, b, atol=2e-3, rtol=0)

    def test_texture_is_low_where_the_image_is_flat(self):
        left = torch.rand(1, 1, 32, 64)
        left[..., :, :32] = 0.5  # left half textureless
        cues = confidence_cues(left, left.clone(), torch.zeros(1, 1, 32, 64), 8, levels=1)
        texture = cues[0, CUE_NAMES.index("texture")]
        assert texture[:, 4:24].max() < texture[:, 40:60].min()

    def test_peak_margin_is_low_on_repetitive_texture(self):
        x = torch.arange(96.0)
        stripes = (0.5 + 0.5 * torch.sin(2 * torch.pi * x / 8)).expand(1, 1, 32, 96).contiguous()
        noise = torch.rand(1, 1, 32, 96)
        margin = {}
        for name, left in (("stripes", stripes), ("random", noise)):
            right = torch.roll(left, -3, dims=-1)
            cues = confidence_cues(left, right, torch.full((1, 1, 32, 96), 3.0), 30, levels=1)
            margin[name] = float(cues[0, CUE_NAMES.index("peak_margin"), 8:-8, 40:-8].mean())
        assert margin["stripes"] < 0.1 < margin["random"]

    def test_uniqueness_flags_a_pixel_hidden_behind_a_nearer_one(self):
        d = torch.zeros(1, 1, 1, 10)
        d[..., 5] = 2.0  # pixel 5 lands on right pixel 3, which pixel 3 (d = 0) claims too
        cues = confidence_cues(torch.rand(1, 1, 1, 10), torch.rand(1, 1, 1, 10), d, 4, window=1, levels=1, radius=2)
        unique = cues[0, CUE_NAMES.index("uniqueness"), 0]
        assert unique[3] == pytest.approx(1.0) and unique[5] == 0 and unique[[0, 1, 2, 4, 6]].abs().max() == 0

    def test_lookalikes_flag_a_fattened_background_not_the_foreground(self):
        # an image edge at x = 20 between a textured background (d = 4) and a brighter textured
        # foreground (d = 12), whose disparity the raw map carries 3 px into the background
        torch.manual_seed(0)
        grey = torch.rand(1, 1, 24, 40) * 0.2
        grey[..., 20:] += 1.0
        d = torch.full((1, 1, 24, 40), 4.0)
        d[..., 17:] = 12.0
        std = window_moments(grey, 7)[1]
        behind, ahead = lookalike_disagreement(grey, std, d)[0, :, 12]
        assert behind[17:20].min() > 0.3  # fattened: the rest of the background lies behind
        assert behind[22:34].max() < 0.02 and ahead[22:34].max() < 0.02  # the foreground is fine
        assert behind[:10].max() == 0 and ahead[:10].max() == 0  # far background: all agree
        assert ahead[11:17].max() > 0.05  # correct background beside the fattened band
        assert ahead[11:17].max() < behind[17:20].min()

    def test_lookalikes_ignore_gain_offset_and_slant(self):
        grey = torch.rand(2, 1, 20, 30)
        std = window_moments(grey, 7)[1]
        slant = torch.arange(30.0).view(1, 1, 1, 30).expand(2, 1, 20, 30) * 0.24  # 0.24 px per px
        cues = lookalike_disagreement(grey, std, slant)
        assert cues.shape == (2, 2, 20, 30) and cues.abs().max() == 0
        d = torch.randint(0, 9, (2, 1, 20, 30)).float()
        torch.testing.assert_close(
            lookalike_disagreement(grey, std, d), lookalike_disagreement(3 * grey + 7, 3 * std, d), atol=1e-5, rtol=0
        )

    @pytest.mark.parametrize("shape", [(2, 1, 33, 47), (1, 1, 5, 3), (1, 1, 1, 1)])
    def test_lookalike_kernel_equals_the_torch_form(self, shape, monkeypatch):
        # the CPU float32 path is the numba kernel; its one difference is its own exp
        torch.manual_seed(1)
        grey = torch.rand(shape)
        grey[..., : shape[-1] // 2] *= 0.05  # flat and textured regions, steps of disparity
        std = torch.rand(shape) * 0.3
        d = torch.randint(0, 12, shape).float()
        compiled = lookalike_disagreement(grey, std, d)
        monkeypatch.setattr(lookalike_module, "_compiled_lookalike", lambda *tensors: False)
        reference = lookalike_disagreement(grey, std, d)
        torch.testing.assert_close(compiled, reference, atol=1e-6, rtol=0)

    def test_lookalike_kernel_takes_only_float32_cpu_tensors_outside_autograd(self):
        grey = torch.rand(1, 1, 8, 8)
        assert lookalike_module._compiled_lookalike(grey, grey, grey)
        assert not lookalike_module._compiled_lookalike(grey.double(), grey.double(), grey.double())
        assert not lookalike_module._compiled_lookalike(grey.requires_grad_(), grey, grey)
        std = window_moments(grey, 3)[1]
        lookalike_disagreement(grey, std, torch.zeros(1, 1, 8, 8)).sum().backward()  # torch form: differentiable
        assert grey.grad is not None and torch.isfinite(grey.grad).all()

    def test_exception(self):
        with pytest.raises(ValueError, match="disparity"):
            confidence_cues(torch.rand(1, 1, 8, 16), torch.rand(1, 1, 8, 16), torch.zeros(1, 1, 8, 15), 4)
        with pytest.raises(ValueError, match="window must be odd"):
            ConfidenceCues(8, window=4)
        with pytest.raises(ValueError, match="same shape"):
            confidence_cues(torch.rand(1, 1, 8, 16), torch.rand(1, 3, 8, 16), torch.zeros(1, 1, 8, 16), 4)

    def test_dynamo(self, scene):
        left, right = scene["left"][None], scene["right"][None]
        d = HierarchicalZNCCMatcher(24, levels=2)(left, right).disparity
        compiled = torch.compile(ConfidenceCues(24, levels=2), backend="eager")
        torch.testing.assert_close(compiled(left, right, d), confidence_cues(left, right, d, 24, levels=2))


def test_window_moments_match_a_direct_computation():
    image = torch.rand(2, 3, 9, 11)
    mean, std = window_moments(image, 5)
    patch = image[1, :, 2:7, 3:8]  # the full window centred at (4, 5)
    assert mean[1, 0, 4, 5] == pytest.approx(float(patch.mean()), abs=1e-6)
    assert std[1, 0, 4, 5] == pytest.approx(float(patch.std(unbiased=False)), abs=1e-5)
    assert torch.equal(mean[..., 0, :], mean[..., 2, :])  # border rows take the nearest full window


def test_peak_margin_ignores_unsearched_candidates():
    volume = torch.tensor([-float("inf"), 0.9, 0.5, 0.2, -float("inf")]).view(1, 5, 1, 1)  # 0.5: the flank
    assert float(peak_margin(volume)) == pytest.approx(0.7)
    assert float(peak_margin(torch.full((1, 3, 1, 1), -float("inf")))) == 0.0


@pytest.mark.parametrize(("height", "width"), [(50, 93), (64, 96)])
def test_peak_margin_reaches_each_pixel_from_its_matcher_parent(height, width):
    # the pyramid floors odd sizes (93 -> 46 -> 23): the factor is 4 at every size
    left = torch.rand(1, 1, height, width)
    right = torch.roll(left, -3, dims=-1)
    matcher = HierarchicalZNCCMatcher(24, levels=3, backend="torch")
    match, cues = matcher.match_with_cues(left, right)
    coarse_l, coarse_r = (
        F.avg_pool2d(F.avg_pool2d(left - left.mean(), 2), 2),
        F.avg_pool2d(F.avg_pool2d(right - right.mean(), 2), 2),
    )
    volume = zncc_cost_volume(coarse_l, coarse_r, 6, 7)
    margin = peak_margin(volume)
    rows = (torch.arange(height) // 4).clamp(max=margin.shape[-2] - 1)
    cols = (torch.arange(width) // 4).clamp(max=margin.shape[-1] - 1)
    expected = margin[0, 0][rows[:, None], cols[None, :]]
    torch.testing.assert_close(cues[0, CUE_NAMES.index("peak_margin")], expected, atol=1e-5, rtol=0)


def test_cue_map_names_the_channel_and_its_problems():
    from kstereo.matching.cues import cue_map

    cues = torch.rand(2, 6, 5, 7)
    assert torch.equal(cue_map(cues, "uniqueness"), cues[:, 3:4])
    with pytest.raises(ValueError, match="unknown cue 'sharpness'"):
        cue_map(cues, "sharpness")
    with pytest.raises(ValueError, match="hold no 'lookalike_ahead' channel"):
        cue_map(cues[:, :4], "lookalike_ahead")
