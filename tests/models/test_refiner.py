import pytest
import torch

from kstereo.layers import MCDropout
from kstereo.models import BayesianRefiner, RefinerOutput, mc_mode

PAPER = {True: 19_180 + 5_081, False: 12_824 + 941}

SMALL = dict(
    stem_channels=4,
    context_channels=2,
    context_windows=(2,),
    regression_channels=(4, 4),
    hardswish_channels=(4,),
    outlier_channels=(25,),
    variational_outlier=1,
)


def inputs(b=2, h=13, w=29, taps=7, device="cpu", dtype=torch.float32):
    return (
        torch.rand(b, 1, h, w, device=device, dtype=dtype) * 50,
        torch.rand(b, taps, h, w, device=device, dtype=dtype) * 2 - 1,
        torch.ones(b, taps, h, w, device=device, dtype=dtype),
    )


class TestBayesianRefiner:
    def test_smoke(self, device, dtype):
        model = BayesianRefiner().to(device, dtype).eval()
        out = model(*inputs(device=device, dtype=dtype))
        assert isinstance(out, RefinerOutput)
        for t in out:
            assert t.device.type == device.type and t.dtype == dtype and torch.isfinite(t).all()
        assert model.kl().device.type == device.type and model.kl().dtype == dtype
        assert model.prior_l2().device.type == device.type

    @pytest.mark.parametrize(("batch", "height", "width"), [(1, 1, 1), (2, 13, 29), (1, 40, 3)])
    @pytest.mark.parametrize("radius", [1, 3])
    @pytest.mark.parametrize("outlier_branch", [True, False])
    def test_cardinality(self, batch, height, width, radius, outlier_branch, device):
        model = BayesianRefiner(radius=radius, outlier_branch=outlier_branch, **SMALL).to(device).eval()
        out = model(*inputs(batch, height, width, 2 * radius + 1, device=device))
        assert out.disparity.shape == out.p_out.shape == out.delta.shape == (batch, 1, height, width)
        assert ((out.p_out >= 0) & (out.p_out <= 1)).all()

    def test_disparity_is_d_raw_plus_delta(self, device):
        model = BayesianRefiner().to(device).eval()
        d, v, s = inputs(device=device)
        out = model(d, v, s)
        torch.testing.assert_close(out.disparity, d + out.delta)

    @pytest.mark.parametrize("outlier_branch", [True, False])
    def test_parameter_budget_within_15_percent(self, outlier_branch):
        counts = BayesianRefiner(outlier_branch=outlier_branch).parameter_counts()
        total = counts["point"] + counts["variational_extra"]
        assert abs(total - PAPER[outlier_branch]) / PAPER[outlier_branch] < 0.15, counts

    def test_shapes_and_ranges_odd_sizes(self):
        model = BayesianRefiner().eval()
        out = model(*inputs(h=13, w=29))
        assert out.disparity.shape == out.p_out.shape == out.delta.shape == (2, 1, 13, 29)
        assert ((out.p_out >= 0) & (out.p_out <= 1)).all()
        tiny = model(*inputs(b=1, h=1, w=1))
        assert torch.isfinite(tiny.disparity).all()

    def test_no_outlier_branch_gives_zero_p_out(self):
        out = BayesianRefiner(outlier_branch=False).eval()(*inputs())
        assert (out.p_out == 0).all()

    def test_translation_invariance_in_disparity(self):
        """Adding a constant to d_raw shifts the output by the same constant."""
        model = BayesianRefiner().eval()
        d, v, s = inputs()
        a, b = model(d, v, s), model(d + 37.0, v, s)
        torch.testing.assert_close(b.disparity, a.disparity + 37.0, atol=1e-4, rtol=0)
        torch.testing.assert_close(b.p_out, a.p_out)

    def test_single_pass_deterministic_and_mc_spread(self):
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

    def test_predict_is_the_single_pass_inside_mc_mode(self):
        """predict clears the MC flags for its own call (dropout flattened, variational means)."""
        model = BayesianRefiner()
        d, v, s = inputs()
        want = model.predict(d, v, s)
        model.regression[-1].mode = "sample"  # a layer set to sample by hand is cleared too
        with mc_mode(model.eval()):
            first, second = model.predict(d, v, s), model.predict(d, v, s)
            assert all(m.mc for m in model.modules() if isinstance(m, MCDropout))  # restored after predict
            assert {m.mode for m in model.variational_layers()} == {"sample"}
            assert not torch.equal(model(d, v, s).disparity, model(d, v, s).disparity)
        for got in (first, second):
            torch.testing.assert_close(got.disparity, want.disparity, rtol=0, atol=0)
            torch.testing.assert_close(got.p_out, want.p_out, rtol=0, atol=0)
        assert model.regression[-1].mode == "sample"
        model.regression[-1].mode = None
        torch.testing.assert_close(model.predict(d, v, s).disparity, want.disparity, rtol=0, atol=0)

    def test_mc_mode_restores_on_errors(self):
        model = BayesianRefiner().eval()
        model.regression[-1].mode = "mean"
        with pytest.raises(ValueError, match="d_raw must have shape"), mc_mode(model):
            assert all(m.mc for m in model.modules() if isinstance(m, MCDropout))
            model(torch.zeros(1, 2, 4, 4), torch.zeros(1, 7, 4, 4), torch.zeros(1, 7, 4, 4))
        assert not any(m.mc for m in model.modules() if isinstance(m, MCDropout))
        assert model.regression[-1].mode == "mean"
        assert {m.mode for m in model.variational_layers() if m is not model.regression[-1]} == {None}

    def test_kl_and_prior_terms_differentiable(self):
        model = BayesianRefiner()
        (model.kl() + model.prior_l2()).backward()
        assert any(
            p.grad is not None and p.grad.abs().sum() > 0 for n, p in model.named_parameters() if n.endswith("_rho")
        )

    def test_kl_sums_the_variational_layers(self):
        model = BayesianRefiner()
        layers = model.variational_layers()
        assert len(layers) == 1 + 1 + 2  # one LeakyHardswish layer, the output layer, two outlier layers
        torch.testing.assert_close(model.kl(), sum(m.kl() for m in layers))

    def test_every_parameter_learns(self):
        """In training (sampling, dropout on) the outputs reach every parameter: no dead branch."""
        model = BayesianRefiner().train()
        out = model(*inputs())
        (out.disparity.sum() + out.p_out.sum()).backward()
        dead = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
        assert not dead

    @pytest.mark.slow  # float64 gradcheck through the whole model
    def test_gradcheck_small(self, device):
        model = BayesianRefiner(radius=1, **SMALL).to(device).double().eval()
        d = torch.rand(1, 1, 4, 5, device=device, dtype=torch.float64) * 5
        v = torch.rand(1, 3, 4, 5, device=device, dtype=torch.float64, requires_grad=True)
        s = torch.ones(1, 3, 4, 5, device=device, dtype=torch.float64)
        assert torch.autograd.gradcheck(lambda x: model(d, x, s).disparity, (v,))
        assert torch.autograd.gradcheck(lambda x: model(d, x, s).p_out, (v,))

    def test_errors(self):
        model = BayesianRefiner(radius=3)
        d, v, s = inputs(taps=5)
        with pytest.raises(ValueError, match=r"cost_volume must have shape \(B, 7, H, W\)"):
            model(d, v, s)
        d, v, s = inputs()
        with pytest.raises(ValueError, match="share B, H and W"):
            model(d[..., :5], v, s)
        with pytest.raises(ValueError, match="end with the head's 25"):
            BayesianRefiner(outlier_channels=(40, 24))

    def test_exception(self):
        with pytest.raises(ValueError, match="radius must be >= 1, got 0"):
            BayesianRefiner(radius=0)
        with pytest.raises(ValueError, match=r"regression_channels must name the 2 shared layers, got \(48,\)"):
            BayesianRefiner(regression_channels=(48,))
        with pytest.raises(ValueError, match=r"variational_regression must be in \[0, 2\], got 3"):
            BayesianRefiner(variational_regression=3)
        with pytest.raises(ValueError, match=r"variational_outlier must be in \[0, 3\], got 4"):
            BayesianRefiner(variational_outlier=4)
        BayesianRefiner(outlier_branch=False, outlier_channels=(40, 24))  # unused without the branch
        model = BayesianRefiner()
        d, v, s = inputs()
        with pytest.raises(TypeError, match="d_raw must be a floating-point tensor"):
            model(d.long(), v, s)
        with pytest.raises(ValueError, match=r"d_raw must have shape \(B, 1, H, W\), got \(2, 2, 13, 29\)"):
            model(d.expand(2, 2, 13, 29), v, s)
        with pytest.raises(ValueError, match=r"support must have shape \(B, 7, H, W\), got \(2, 7, 13\)"):
            model(d, v, s[..., 0])
        with pytest.raises(ValueError, match="passes must be >= 2, got 1"):
            model.predict_mc(d, v, s, passes=1)

    def test_compile_smoke(self, torch_optimizer):
        model = BayesianRefiner().eval()
        compiled = torch_optimizer(model, fullgraph=True)
        d, v, s = inputs()
        torch.testing.assert_close(compiled(d, v, s).disparity, model(d, v, s).disparity)
        torch.testing.assert_close(compiled(d, v, s).p_out, model(d, v, s).p_out)
