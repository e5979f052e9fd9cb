import pytest
import torch
import torch.nn.functional as F

from kstereo.layers import LeakyHardswish, leaky_hardswish


class TestLeakyHardswish:
    def test_smoke(self, device, dtype):
        x = torch.randn(2, 3, 4, 5, device=device, dtype=dtype)
        out = LeakyHardswish(0.2)(x)
        assert out.device.type == device.type and out.dtype == dtype
        assert "negative_slope=0.2" in repr(LeakyHardswish(0.2))

    @pytest.mark.parametrize("shape", [(), (7,), (2, 3), (1, 4, 5, 6), (3, 1, 2, 1, 2)])
    def test_cardinality(self, shape, device, dtype):
        assert leaky_hardswish(torch.randn(shape, device=device, dtype=dtype)).shape == shape

    def test_formula(self, device, dtype):
        x = torch.linspace(-3, 3, 61, device=device, dtype=dtype)
        expected = x * torch.clamp((x + 1) / 2, 0, 1) + 0.2 * x
        torch.testing.assert_close(leaky_hardswish(x, 0.2), expected)
        torch.testing.assert_close(LeakyHardswish(0.2)(x), expected)
        # non-zero derivative everywhere (but at the two kinks)
        xg = torch.tensor([-2.0, -0.5, 0.3, 2.0], device=device, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda t: leaky_hardswish(t, 0.1), (xg,))
        leaky_hardswish(xg, 0.1).sum().backward()
        assert (xg.grad != 0).all()

    def test_gate_spans_minus_one_to_one(self, device, dtype):
        """(x + 1) / 2, not MobileNetV3's (x + 3) / 6: the gate closes at -1 and opens fully at 1."""
        x = torch.tensor([-1.0, 0.0, 0.5, 1.0], device=device, dtype=dtype)
        torch.testing.assert_close(
            leaky_hardswish(x, 0.0), torch.tensor([0.0, 0.0, 0.375, 1.0], device=device, dtype=dtype)
        )
        assert not torch.allclose(leaky_hardswish(x, 0.0), F.hardswish(x))
        torch.testing.assert_close(leaky_hardswish(x, 0.0), F.hardswish(3 * x) / 3)  # the same shape, rescaled

    def test_default_slope(self, device):
        x = torch.tensor([-3.0, 4.0], device=device)
        torch.testing.assert_close(leaky_hardswish(x), torch.tensor([-0.3, 4.4], device=device))
        torch.testing.assert_close(LeakyHardswish()(x), leaky_hardswish(x))

    def test_exception(self):
        with pytest.raises(TypeError, match="floating-point"):
            leaky_hardswish(torch.arange(3))
        with pytest.raises(TypeError, match="x must be a floating-point tensor"):
            LeakyHardswish()(torch.zeros(2, dtype=torch.uint8))
        with pytest.raises(ValueError, match="negative_slope must be >= 0.0, got -0.1"):
            LeakyHardswish(-0.1)
        with pytest.raises(ValueError, match="negative_slope must be a finite number, got nan"):
            LeakyHardswish(float("nan"))
        with pytest.raises(TypeError, match="negative_slope must be a number, got str"):
            LeakyHardswish("0.1")

    def test_function_rejects_a_nan_slope(self):
        with pytest.raises(ValueError, match="negative_slope must be a finite number"):
            leaky_hardswish(torch.ones(3), float("nan"))

    def test_gradcheck(self, device):
        # away from the kinks at -1 and 1, where the derivative jumps: one channel per linear piece
        low = torch.tensor([-3.0, -0.9, 1.1], device=device, dtype=torch.float64).view(1, 3, 1)
        x = low + torch.rand(2, 3, 4, device=device, dtype=torch.float64) * 1.8
        x.requires_grad_(True)
        assert torch.autograd.gradcheck(LeakyHardswish(0.1), (x,))

    def test_module_equals_function(self, device, dtype):
        x = torch.randn(2, 3, 4, 5, device=device, dtype=dtype) * 2
        for slope in (0.0, 0.1, 0.3):
            torch.testing.assert_close(LeakyHardswish(slope)(x), leaky_hardswish(x, slope))

    def test_dynamo(self, device, dtype, torch_optimizer):
        layer = LeakyHardswish(0.1)
        compiled = torch_optimizer(layer, fullgraph=True)
        x = torch.randn(2, 3, 4, 5, device=device, dtype=dtype) * 2
        torch.testing.assert_close(compiled(x), layer(x))
