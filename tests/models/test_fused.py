import pytest
import torch

from kstereo.models import BayesianRefiner, FusedRefiner


def inputs(b=2, h=13, w=29, taps=7, dtype=torch.float32):
    d = (torch.rand(b, 1, h, w) * 8 + 40).to(dtype)
    return d, (torch.rand(b, taps, h, w) * 2 - 1).to(dtype), (torch.rand(b, taps, h, w) > 0.2).to(dtype)


def scrambled(**kwargs) -> BayesianRefiner:
    """A refiner with every weight random (the untrained one has near-zero output layers and
    identity head filters, which would hide mistakes in them)."""
    model = BayesianRefiner(**kwargs).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.normal_(0.0, 0.3)
    return model


def assert_same(model, fused, args, tol=5e-6):
    """Equal to float rounding: within ``tol`` of the output's own scale (the summation order differs)."""
    want, got = model.predict(*args), fused(*args)
    for name, a, b in zip(("disparity", "p_out", "delta"), want, got, strict=True):
        scale = max(1.0, float(a.abs().max()))
        torch.testing.assert_close(b, a, atol=tol * scale, rtol=0, msg=lambda m, n=name: f"{n}: {m}")


@pytest.mark.parametrize(("h", "w"), [(1, 1), (13, 29), (64, 64), (97, 50), (130, 17)])
def test_equals_layer_by_layer_prediction(h, w):
    model = scrambled()
    assert_same(model, FusedRefiner(model, band_rows=32, chunk_pixels=300), inputs(h=h, w=w))


def test_equals_in_float64_and_without_outlier_branch():
    model = scrambled(outlier_branch=False).double()
    fused = FusedRefiner(model, band_rows=16)
    args = inputs(h=40, w=33, dtype=torch.float64)
    assert_same(model, fused, args, tol=1e-12)
    assert (fused(*args).p_out == 0).all()


def test_non_nested_pool_windows_pool_directly():
    model = scrambled(context_windows=(3, 4, 6))
    assert_same(model, FusedRefiner(model, band_rows=12), inputs(h=41, w=37))


def test_shipped_weights_on_a_matched_pair():
    from kstereo.data.render import RenderConfig, render_scene
    from kstereo.inference import pretrained
    from kstereo.matching import HierarchicalZNCCMatcher

    scene = render_scene(7, RenderConfig(height=96, width=128, max_disparity=40))
    match = HierarchicalZNCCMatcher(40, levels=2)(scene["left"][None], scene["right"][None])
    model = pretrained()
    assert_same(model, FusedRefiner(model), (match.disparity, match.cost_volume, match.support))


def test_single_pass_whatever_the_mode_and_follows_weight_changes():
    model = scrambled()
    fused = FusedRefiner(model, band_rows=16)
    args = inputs()
    model.train()  # sampling and dropout would be on in a plain forward
    assert_same(model, fused, args)
    assert model.training
    with torch.no_grad():
        model.regression[-1].bias_mu.add_(1.5)
    assert_same(model, fused, args)


def test_compiles():
    model = scrambled()
    fused = FusedRefiner(model, band_rows=16, chunk_pixels=512)
    args = inputs(b=1, h=16, w=24)
    compiled = torch.compile(fused, dynamic=False)
    torch.testing.assert_close(compiled(*args).disparity, fused(*args).disparity, atol=1e-5, rtol=1e-5)


def test_errors_name_the_problem():
    with pytest.raises(TypeError, match="BayesianRefiner"):
        FusedRefiner(torch.nn.Conv2d(1, 1, 1))
    with pytest.raises(ValueError, match="multiple of 16"):
        FusedRefiner(BayesianRefiner(), band_rows=24)
    with pytest.raises(ValueError, match="chunk_pixels"):
        FusedRefiner(BayesianRefiner(), chunk_pixels=0)
    fused = FusedRefiner(BayesianRefiner())
    d, v, s = inputs()
    with pytest.raises(ValueError, match="cost_volume must have shape"):
        fused(d, v[:, :5], s)
    with pytest.raises(TypeError, match="floating-point"):
        fused(d.long(), v, s)
