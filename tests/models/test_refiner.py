import pytest
import torch

from kstereo.models import BayesianRefiner, mc_mode

PAPER = {True: 19_180 + 5_081, False: 12_824 + 941}


def inputs(b=2, h=13, w=29, taps=7):
    return torch.rand(b, 1, h, w) * 50, torch.rand(b, taps, h, w) * 2 - 1, torch.ones(b, taps, h, w)


@pytest.mark.parametrize("outlier_branch", [True, False])
def test_parameter_budget_within_15_percent(outlier_branch):
    counts = BayesianRefiner(outlier_branch=outlier_branch).parameter_counts()
    total = counts["point"] + counts["variational_extra"]
    assert abs(total - PAPER[outlier_branch]) / PAPER[outlier_branch] < 0.15, counts


def test_shapes_and_ranges_odd_sizes():
    model = BayesianRefiner().eval()
    out = model(*inputs(h=13, w=29))
    assert out.disparity.shape == out.p_out.shape == out.delta.shape == (2, 1, 13, 29)
    assert ((out.p_out >= 0) & (out.p_out <= 1)).all()
    tiny = model(*inputs(b=1, h=1, w=1))
    assert torch.isfinite(tiny.disparity).all()


def test_no_outlier_branch_gives_zero_p_out():
    out = BayesianRefiner(outlier_branch=False).eval()(*inputs())
    assert (out.p_out == 0).all()


def test_translation_invariance_in_disparity():
    """Adding a constant to d_raw shifts the output by the same constant."""
    model = BayesianRefiner().eval()
    d, v, s = inputs()
    a, b = model(d, v, s), model(d + 37.0, v, s)
    torch.testing.assert_close(b.disparity, a.disparity + 37.0, atol=1e-4, rtol=0)
    torch.testing.assert_close(b.p_out, a.p_out)


def test_single_pass_deterministic_and_mc_spread():
    model = BayesianRefiner()
    d, v, s = inputs()
    first, second = model.predict(d, v, s), model.predict(d, v, s)
    torch.testing.assert_close(first.disparity, second.disparity)
    assert model.training  # predict restores the mode
    mean, std, p_mean = model.predict_mc(d, v, s, passes=4)
    assert mean.shape == std.shape == p_mean.shape == (2, 1, 13, 29)
    assert (std > 0).any()
    with mc_mode(model.eval()):
        assert not torch.equal(model(d, v, s).disparity, model(d, v, s).disparity)
    torch.testing.assert_close(model(d, v, s).disparity, first.disparity)


def test_kl_and_prior_terms_differentiable():
    model = BayesianRefiner()
    (model.kl() + model.prior_l2()).backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for n, p in model.named_parameters() if n.endswith("_rho"))


def test_gradcheck_small():
    model = (
        BayesianRefiner(
            radius=1,
            stem_channels=4,
            context_channels=2,
            context_windows=(2,),
            regression_channels=(4, 4),
            hardswish_channels=(4,),
            outlier_channels=(25,),
            variational_outlier=1,
        )
        .double()
        .eval()
    )
    d = torch.rand(1, 1, 4, 5, dtype=torch.float64) * 5
    v = torch.rand(1, 3, 4, 5, dtype=torch.float64, requires_grad=True)
    s = torch.ones(1, 3, 4, 5, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda x: model(d, x, s).disparity, (v,))


def test_errors():
    model = BayesianRefiner(radius=3)
    d, v, s = inputs(taps=5)
    with pytest.raises(ValueError, match=r"cost_volume must have shape \(B, 7, H, W\)"):
        model(d, v, s)
    d, v, s = inputs()
    with pytest.raises(ValueError, match="share B, H and W"):
        model(d[..., :5], v, s)
    with pytest.raises(ValueError, match="end with the head's 25"):
        BayesianRefiner(outlier_channels=(40, 24))


def test_compile_smoke():
    model = BayesianRefiner().eval()
    compiled = torch.compile(model, backend="eager")
    d, v, s = inputs()
    torch.testing.assert_close(compiled(d, v, s).disparity, model(d, v, s).disparity)
