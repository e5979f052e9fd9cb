import pytest
import torch

from kstereo.layers import MCDropout, mc_dropout


class TestMCDropout:
    def test_smoke(self, device, dtype):
        layer = MCDropout(0.3)
        x = torch.rand(2, 3, 4, 5, device=device, dtype=dtype)
        out = layer(x)
        assert out.device.type == device.type and out.dtype == dtype
        assert "p=0.3" in repr(layer)

    @pytest.mark.parametrize("shape", [(7,), (2, 3), (1, 4, 5, 6), (2, 1, 3, 1, 2)])
    @pytest.mark.parametrize("active", [True, False])
    def test_cardinality(self, shape, active, device, dtype):
        assert mc_dropout(torch.rand(shape, device=device, dtype=dtype), 0.5, active=active).shape == shape

    def test_modes(self):
        layer = MCDropout(0.5)
        x = torch.ones(1, 1, 50, 50)
        assert (layer(x) == 0).any()  # training
        layer.eval()
        assert torch.equal(layer(x), x)
        layer.mc = True
        assert (layer(x) == 0).any()
        assert torch.equal(mc_dropout(x, 0.5, active=False), x)
        with pytest.raises(ValueError, match=r"\[0, 1\)"):
            MCDropout(1.0)

    def test_inverted_scaling(self, device, dtype):
        """Kept values are scaled by 1 / (1 - p), so the flattened identity is the expectation."""
        x = torch.ones(200, 200, device=device, dtype=dtype)
        out = mc_dropout(x, 0.25)
        kept = out != 0
        torch.testing.assert_close(out[kept], torch.full_like(out[kept], 1 / 0.75))
        assert abs(float(kept.to(dtype).mean()) - 0.75) < 0.01
        assert abs(float(out.mean()) - 1.0) < 0.02

    def test_zero_probability_is_identity_while_training(self, device):
        x = torch.rand(3, 4, device=device)
        assert torch.equal(MCDropout(0.0).train()(x), x)

    def test_module_equals_function(self, device, dtype):
        x = torch.rand(2, 3, 8, 8, device=device, dtype=dtype)
        layer = MCDropout(0.4)
        torch.manual_seed(3)
        got = layer.train()(x)
        torch.manual_seed(3)
        torch.testing.assert_close(got, mc_dropout(x, 0.4, active=True))
        assert torch.equal(layer.eval()(x), mc_dropout(x, 0.4, active=False))

    def test_exception(self):
        with pytest.raises(ValueError, match=r"dropout probability p must be in \[0, 1\), got 1.0"):
            MCDropout(1.0)
        with pytest.raises(ValueError, match=r"p must be >= 0.0, got -0.1"):
            MCDropout(-0.1)
        with pytest.raises(ValueError, match="p must be a finite number, got nan"):
            MCDropout(float("nan"))
        with pytest.raises(TypeError, match="p must be a number, got bool"):
            MCDropout(True)
        with pytest.raises(ValueError, match=r"dropout probability p must be in \[0, 1\), got -0.1"):
            mc_dropout(torch.ones(3), -0.1)
        with pytest.raises(ValueError, match=r"dropout probability p must be in \[0, 1\), got nan"):
            mc_dropout(torch.ones(3), float("nan"))
        with pytest.raises(TypeError, match="x must be a floating-point tensor"):
            mc_dropout(torch.ones(3, dtype=torch.long), 0.1)

    def test_function_rejects_a_non_number_clearly(self):
        with pytest.raises(TypeError) as info:
            mc_dropout(torch.ones(3), "0.1")
        assert "p must be a number, got str" in str(info.value)

    def test_gradcheck(self, device):
        x = torch.rand(2, 3, 4, device=device, dtype=torch.float64, requires_grad=True)

        def dropped(t):
            torch.manual_seed(2)  # one mask for every evaluation
            return mc_dropout(t, 0.5, active=True)

        assert torch.autograd.gradcheck(dropped, (x,))
        assert torch.autograd.gradcheck(lambda t: mc_dropout(t, 0.5, active=False), (x,))

    def test_dynamo(self, device, dtype, torch_optimizer):
        layer = MCDropout(0.5).eval()
        compiled = torch_optimizer(layer, fullgraph=True)
        x = torch.rand(2, 3, 4, 5, device=device, dtype=dtype)
        assert torch.equal(compiled(x), x)
        layer.mc = True  # a guard on the attribute: recompiled, now sampling
        out = compiled(x)
        assert (out == 0).any() and torch.allclose(out[out != 0], 2 * x[out != 0])
