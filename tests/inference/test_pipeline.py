import pytest
import torch

from kstereo.inference import StereoPipeline
from kstereo.models import BayesianRefiner


def test_pipeline_from_checkpoint(weights, pair):
    _, scene = pair
    pipe = StereoPipeline.from_checkpoint(weights, max_disparity=24)
    out = pipe(scene["left"][None], scene["right"][None])
    assert out.disparity.shape == out.p_out.shape == out.raw_disparity.shape == out.validated.shape == (1, 1, 60, 96)
    assert out.validated.dtype == torch.bool
    rgb = pipe(scene["left_rgb"][None], scene["right_rgb"][None])  # colour works too
    assert rgb.disparity.shape == (1, 1, 60, 96)


def test_pipeline_rejects_bad_input(weights):
    pipe = StereoPipeline.from_checkpoint(weights, max_disparity=24)
    with pytest.raises(ValueError, match="same shape"):
        pipe(torch.rand(1, 1, 30, 40), torch.rand(1, 3, 30, 40))
    with pytest.raises(ValueError, match="smaller than the image width"):
        pipe(torch.rand(1, 1, 30, 20), torch.rand(1, 1, 30, 20))
    with pytest.raises(ValueError, match="threshold"):
        StereoPipeline(BayesianRefiner(), threshold=2.0)


def test_pipeline_fused_and_layer_by_layer_agree(weights, pair):
    _, scene = pair
    left, right = scene["left"][None], scene["right"][None]
    fast = StereoPipeline.from_checkpoint(weights, max_disparity=24)  # fused=None: fused on CPU
    slow = StereoPipeline.from_checkpoint(weights, max_disparity=24, fused=False)
    a, b = fast(left, right), slow(left, right)
    torch.testing.assert_close(a.disparity, b.disparity, atol=1e-4, rtol=0)
    torch.testing.assert_close(a.p_out, b.p_out, atol=1e-5, rtol=0)
    near = (b.p_out - 0.05).abs() < 1e-5  # only pixels on the threshold may flip
    assert torch.equal(a.validated[~near], b.validated[~near])


def test_a_refiner_with_cues_runs_fused_tiled_and_layer_by_layer(pair):
    _, scene = pair
    left, right = scene["left"][None], scene["right"][None]
    refiner = BayesianRefiner(radius=3, cue_channels=4).eval()
    with torch.no_grad():  # cues must reach the output: make their stem weights count
        refiner.stem[0].weight[:, -4:].mul_(50)
    fused = StereoPipeline(refiner, 24, levels=2)(left, right)
    layered = StereoPipeline(refiner, 24, levels=2, fused=False)(left, right)
    tiled = StereoPipeline(refiner, 24, levels=2, tile=32)(left, right)
    for other in (layered, tiled):
        torch.testing.assert_close(fused.disparity, other.disparity, atol=1e-4, rtol=0)
        torch.testing.assert_close(fused.p_out, other.p_out, atol=1e-5, rtol=0)
    match, cues = StereoPipeline(refiner, 24, levels=2).matcher.match_with_cues(left, right)
    without = refiner(*match, torch.zeros_like(cues))
    assert (without.p_out - fused.p_out).abs().max() > 1e-3  # the cues changed the answer


def test_a_refiner_reads_the_first_cue_channels():
    # cues are only appended: a refiner trained on the first 4 ignores the later ones
    refiner = BayesianRefiner(cue_channels=4).eval()
    d, v, s = torch.rand(1, 1, 16, 16) * 9, torch.rand(1, 7, 16, 16), torch.ones(1, 7, 16, 16)
    cues = torch.rand(1, 6, 16, 16)
    with torch.no_grad():
        refiner.stem[0].weight[:, -4:].mul_(50)
        want, got = refiner(d, v, s, cues[:, :4]), refiner(d, v, s, cues)
        other = refiner(d, v, s, torch.cat([cues[:, :4], torch.rand(1, 2, 16, 16)], 1))
    assert torch.equal(want.p_out, got.p_out) and torch.equal(want.p_out, other.p_out)


def test_cues_must_match_the_refiner():
    d, v, s = torch.zeros(1, 1, 16, 16), torch.zeros(1, 7, 16, 16), torch.ones(1, 7, 16, 16)
    with pytest.raises(ValueError, match="takes 4 cue channels"):
        BayesianRefiner(cue_channels=4)(d, v, s)
    with pytest.raises(ValueError, match="takes no cues"):
        BayesianRefiner()(d, v, s, torch.zeros(1, 4, 16, 16))
    with pytest.raises(ValueError, match="reads the first 4 cue channels, got 3"):
        BayesianRefiner(cue_channels=4)(d, v, s, torch.zeros(1, 3, 16, 16))
    with pytest.raises(ValueError, match=r"cues must have shape \(B, K, H, W\)"):
        BayesianRefiner(cue_channels=4)(d, v, s, torch.zeros(4, 16, 16))
    with pytest.raises(ValueError, match="share B, H and W"):
        BayesianRefiner(cue_channels=4)(d, v, s, torch.zeros(1, 4, 16, 15))
