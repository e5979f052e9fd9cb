import pytest
import torch

from kstereo.data.render import RenderConfig, render_scene
from kstereo.matching import HierarchicalZNCCMatcher
from kstereo.matching.verification import (
    FULL_SEARCH_OVERFLOW,
    MIN_FULL_SEARCH_MARGIN,
    FullSearchMargin,
    _margin_torch,
    full_search_margin,
    verification_range,
)
from kstereo.matching.zncc import center_images

SMALL = RenderConfig(height=48, width=96, focal=87.0, min_disparity=4, max_disparity=20, supersample=1)


@pytest.fixture(scope="module")
def scene():
    s = render_scene(5, SMALL)
    left, right = s["left"][None], s["right"][None]
    return left, right, HierarchicalZNCCMatcher(24, levels=2)(left, right).disparity


def _shifted_rows(shift: int, width: int = 72, height: int = 14):
    image = torch.rand(1, 1, height, width + shift, generator=torch.Generator().manual_seed(shift))
    return image[..., :width], image[..., shift:]  # left(x) = right(x - shift)


class TestFullSearchMargin:
    def test_smoke_and_range(self, scene):
        left, right, d = scene
        m = full_search_margin(left, right, d, 24)
        assert m.shape == d.shape and m.dtype == left.dtype
        assert torch.isfinite(m).all() and (m >= -2).all() and (m <= 2).all()

    def test_numba_equals_volume_form(self, scene):
        left, right, d = scene
        reference = _margin_torch(center_images(left), center_images(right), d, 24, 7, 1e-8)
        # float32 with the left factor applied last, against the box sums of the volume
        torch.testing.assert_close(full_search_margin(left, right, d, 24), reference, atol=2e-3, rtol=0)

    @pytest.mark.parametrize("max_disparity", [33, 34, 38])  # an odd count of disparities; past the last window
    def test_numba_equals_volume_form_at_the_range_edges(self, max_disparity):
        left, right = _shifted_rows(9, width=40, height=20)
        d = torch.randint(0, max_disparity + 1, (1, 1, 20, 40)).float()
        reference = _margin_torch(center_images(left), center_images(right), d, max_disparity, 5, 1e-8)
        torch.testing.assert_close(full_search_margin(left, right, d, max_disparity, 5), reference, atol=2e-3, rtol=0)

    def test_right_disparity_is_positive_wrong_one_negative(self):
        left, right = _shifted_rows(6)
        good = full_search_margin(left, right, torch.full((1, 1, 14, 72), 6.0), 20)
        bad = full_search_margin(left, right, torch.full((1, 1, 14, 72), 12.0), 20)
        inside = (slice(None), slice(None), slice(3, 11), slice(30, 69))  # every window fits
        assert (good[inside] > 0.2).all() and (bad[inside] < -0.2).all()
        # +- 1 px still counts as the match itself
        near = full_search_margin(left, right, torch.full((1, 1, 14, 72), 7.0), 20)
        assert (near[inside] > 0.2).all()

    def test_no_verdict_where_no_window_fits_or_no_texture(self):
        left, right = _shifted_rows(4)
        left[..., :, 40:] = 0.5  # textureless right part of the left image
        m = full_search_margin(left, right, torch.full((1, 1, 14, 72), 4.0), 20)
        assert (m[..., :3, :] == 2).all() and (m[..., :, :3] == 2).all()  # windows leave the image
        assert (m[..., 3:11, 43:69] == 2).all()  # a textureless left window matches nothing

    def test_gradient_inputs_take_the_volume_form(self, scene):
        left, right, d = scene
        with_grad = full_search_margin(left.clone().requires_grad_(True), right, d, 24)
        assert not with_grad.requires_grad
        torch.testing.assert_close(with_grad, full_search_margin(left, right, d, 24), atol=2e-3, rtol=0)

    def test_batch_frames_are_independent(self, scene):
        left, right, d = scene
        batch = full_search_margin(torch.cat([left, right]), torch.cat([right, left]), torch.cat([d, d]), 24)
        assert torch.equal(batch[:1], full_search_margin(left, right, d, 24))

    def test_float64_and_colour(self, scene):
        left, right, d = scene
        m64 = full_search_margin(left.double(), right.double(), d.double(), 24)
        assert m64.dtype == torch.float64
        torch.testing.assert_close(m64.float(), full_search_margin(left, right, d, 24), atol=2e-3, rtol=0)
        colour = full_search_margin(left.repeat(1, 3, 1, 1), right.repeat(1, 3, 1, 1), d, 24)
        torch.testing.assert_close(colour, full_search_margin(left, right, d, 24), atol=2e-3, rtol=0)

    def test_module_equals_function(self, scene):
        left, right, d = scene
        layer = FullSearchMargin(24)
        assert torch.equal(layer(left, right, d), full_search_margin(left, right, d, 24))
        assert "max_disparity=24" in repr(layer)

    def test_exceptions(self, scene):
        left, right, d = scene
        with pytest.raises(ValueError, match="disparity must have shape"):
            full_search_margin(left, right, d[0], 24)
        with pytest.raises(ValueError, match="must match the images"):
            full_search_margin(left, right, d[..., :10], 24)
        with pytest.raises(ValueError, match="finite"):
            full_search_margin(left, right, torch.full_like(d, float("nan")), 24)
        with pytest.raises(ValueError, match="smaller than the image width"):
            full_search_margin(left, right, d, 96)
        with pytest.raises(ValueError, match="window"):
            full_search_margin(left, right, d, 24, window=4)
        with pytest.raises(TypeError):
            full_search_margin(left, right, d.long(), 24)
        with pytest.raises(ValueError):
            FullSearchMargin(0)

    def test_default_is_the_best_match(self):
        assert MIN_FULL_SEARCH_MARGIN == 0.0

    def test_dynamo(self, scene):
        left, right, d = scene
        compiled = torch.compile(FullSearchMargin(24), backend="eager")
        assert torch.equal(compiled(left, right, d), full_search_margin(left, right, d, 24))


def test_verification_range_reaches_past_the_matchers_range_below_the_width():
    assert FULL_SEARCH_OVERFLOW == 0.25
    assert verification_range(160, 640) == 200 and verification_range(81, 741) == 102  # rounded up
    assert verification_range(60, 70) == 69 and verification_range(60, 61) == 60  # never past the image
    assert verification_range(16, 64, overflow=0.0) == 16
    with pytest.raises(ValueError, match="overflow"):
        verification_range(16, 64, overflow=-0.1)
    with pytest.raises(TypeError, match="max_disparity"):
        verification_range(16.5, 64)
    with pytest.raises(ValueError, match="width"):
        verification_range(16, 0)


def test_a_surface_nearer_than_the_range_is_beaten_past_it():
    # the whole scene at 30 px, the matcher's range 0..26: whatever it matches in the range, the
    # true match lies past it, where the pipeline's check also searches
    left, right = _shifted_rows(30, width=96, height=16)
    d = torch.full((1, 1, 16, 96), 13.0)  # some in-range disparity
    inside = (slice(None), slice(None), slice(3, 13), slice(40, 93))
    past = full_search_margin(left, right, d, verification_range(26, 96))  # 0..33
    assert (past[inside] < -0.2).all()
