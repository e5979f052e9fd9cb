import pytest
import torch

from kstereo.data.render import RenderConfig, render_scene
from kstereo.inference import StereoPipeline
from kstereo.layers.truncate import cost_volume_truncate
from kstereo.matching import HierarchicalZNCCMatcher
from kstereo.matching.cues import confidence_cues, refresh_cues
from kstereo.matching.propagation import neighbour_offsets, propagate_hypotheses, propagate_match
from kstereo.matching.zncc import center_images, zncc_cost_volume
from kstereo.models import BayesianRefiner

SMALL = RenderConfig(height=64, width=96, focal=87.0, min_disparity=4, max_disparity=20, supersample=1)


def _wrong_band(batch: int = 1):
    torch.manual_seed(0)
    left = torch.rand(batch, 1, 40, 90) - 0.5
    right = torch.roll(left, -6, dims=-1)  # the true disparity is 6 everywhere
    d = torch.full((batch, 1, 40, 90), 6.0)
    d[..., 40:60] = 14.0  # a band of a wrong hypothesis, wider than the re-tested distances
    volume, support = cost_volume_truncate(torch.zeros(batch, 21, 40, 90), d, 3)
    return left, right, d, volume, support


class TestPropagateHypotheses:
    @pytest.mark.parametrize("backend", ["numba", "torch"])
    def test_a_wrong_band_takes_the_neighbours_disparity(self, backend):
        left, right, d, volume, support = _wrong_band(batch=2)
        fixed, new_volume, new_support = propagate_hypotheses(left, right, d, volume, support, 20, backend=backend)
        assert fixed.shape == d.shape and new_volume.shape == volume.shape and new_support.shape == support.shape
        assert (fixed[..., 3:-3, 40:60] == 6).all()
        # the new band is the true ZNCC volume around 6: its centre is a perfect match
        full = zncc_cost_volume(left, right, 20, 7)
        want, _ = cost_volume_truncate(full, fixed, 3)
        torch.testing.assert_close(new_volume[..., 3:-3, 40:60], want[..., 3:-3, 40:60], atol=1e-5, rtol=0)
        assert (new_volume[:, 3, 3:-3, 40:60] > 0.999).all()

    def test_each_round_reads_the_previous_rounds_map(self):
        # a 40 px band: one round reaches 16 px in from each side, the middle needs a second
        left, right, d, volume, support = _wrong_band()
        d[..., 30:70] = 14.0
        volume, support = cost_volume_truncate(torch.zeros(1, 21, 40, 90), d, 3)
        once = propagate_hypotheses(left, right, d, volume, support, 20, iterations=1)[0]
        assert (once[..., 3:-3, 30:46] == 6).all() and (once[..., 3:-3, 54:70] == 6).all()
        assert (once[..., 3:-3, 47:53] == 14).all()
        twice = propagate_hypotheses(left, right, d, volume, support, 20, iterations=2)[0]
        assert (twice[..., 3:-3, 30:70] == 6).all()

    def test_compiled_equals_the_reference_on_a_rendered_scene(self):
        scene = render_scene(5, SMALL)
        left, right = scene["left"][None], scene["right"][None]
        match = HierarchicalZNCCMatcher(24, levels=2)(left, right)
        args = (center_images(left), center_images(right), *match, 24)
        compiled = propagate_hypotheses(*args, backend="numba")
        reference = propagate_hypotheses(*args, backend="torch")
        same = compiled[0] == reference[0]
        assert same.float().mean() > 0.999  # float64 sums against float32 box sums: near ties may flip
        torch.testing.assert_close(compiled[1] * same, reference[1] * same, atol=1e-4, rtol=0)
        assert torch.equal(compiled[2] * same, reference[2] * same)

    def test_unchanged_pixels_keep_the_matchers_outputs(self):
        scene = render_scene(6, SMALL)
        left, right = scene["left"][None], scene["right"][None]
        match = HierarchicalZNCCMatcher(24, levels=2)(left, right)
        out = propagate_hypotheses(center_images(left), center_images(right), *match, 24)
        kept = (out[0] == match.disparity)[:, 0]
        assert kept.float().mean() > 0.5
        assert torch.equal(out[1].permute(0, 2, 3, 1)[kept], match.cost_volume.permute(0, 2, 3, 1)[kept])
        untouched = propagate_hypotheses(center_images(left), center_images(right), *match, 24, iterations=0)
        assert all(t is u for t, u in zip(untouched, match, strict=True))

    def test_margin_guards_against_chance_winners(self):
        # pure noise: with no margin many pixels adopt a neighbour's random disparity
        torch.manual_seed(3)
        left, right = torch.rand(1, 1, 48, 96) - 0.5, torch.rand(1, 1, 48, 96) - 0.5
        d = torch.randint(0, 20, (1, 1, 48, 96)).float()
        volume, support = cost_volume_truncate(zncc_cost_volume(left, right, 20, 7), d, 3)
        loose = (propagate_hypotheses(left, right, d, volume, support, 20, margin=0.0)[0] != d).float().mean()
        strict = (propagate_hypotheses(left, right, d, volume, support, 20, margin=0.5)[0] != d).float().mean()
        assert strict < loose / 5

    def test_exceptions(self):
        left, right, d, volume, support = _wrong_band()
        with pytest.raises(ValueError, match="iterations"):
            propagate_hypotheses(left, right, d, volume, support, 20, iterations=-1)
        with pytest.raises(ValueError, match="backend"):
            propagate_hypotheses(left, right, d, volume, support, 20, backend="cuda")
        with pytest.raises(ValueError, match="must match the pair"):
            propagate_hypotheses(left, right, d[..., :-1], volume, support, 20)
        with pytest.raises(ValueError, match="2r\\+1 channels"):
            propagate_hypotheses(left, right, d, volume[:, :6], support[:, :6], 20)
        with pytest.raises(ValueError, match="numba"):
            propagate_hypotheses(left.requires_grad_(), right, d, volume, support, 20, backend="numba")

    def test_offsets(self):
        offsets = neighbour_offsets((4, 8))
        assert len(offsets) == 16 and (0, 0) not in offsets and (-8, 8) in offsets


def test_propagate_match_refreshes_the_cues_that_read_the_disparity():
    scene = render_scene(7, SMALL)
    left, right = scene["left"][None], scene["right"][None]
    matcher = HierarchicalZNCCMatcher(24, levels=2)
    match, cues = matcher.match_with_cues(left, right)
    new, new_cues = propagate_match(matcher, left, right, match, cues)
    want = confidence_cues(left, right, new.disparity, 24, levels=2)
    torch.testing.assert_close(new_cues[:, 3:], want[:, 3:], atol=1e-5, rtol=0)
    assert torch.equal(new_cues[:, :3], cues[:, :3])
    assert torch.equal(refresh_cues(cues, left, match.disparity, 7, 3)[:, :3], cues[:, :3])


def test_pipeline_propagation_option():
    scene = render_scene(8, SMALL)
    left, right = scene["left"][None], scene["right"][None]
    refiner = BayesianRefiner(radius=3, cue_channels=6)
    plain = StereoPipeline(refiner, max_disparity=24, levels=2)(left, right)
    again = StereoPipeline(refiner, max_disparity=24, levels=2, propagation=0)(left, right)
    assert torch.equal(plain.disparity, again.disparity)
    propagated = StereoPipeline(refiner, max_disparity=24, levels=2, propagation=3)(left, right)
    assert propagated.disparity.shape == plain.disparity.shape and torch.isfinite(propagated.disparity).all()
    with pytest.raises(ValueError, match="propagation"):
        StereoPipeline(refiner, max_disparity=24, levels=2, propagation=-1)
