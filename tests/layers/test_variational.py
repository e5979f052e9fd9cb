import pytest
import torch
import torch.nn.functional as F

from kstereo.layers import VariationalConv1x1, gaussian_kl


class TestGaussianKL:
    def test_zero_at_the_prior(self, device, dtype):
        assert (
            float(gaussian_kl(torch.zeros(4, device=device, dtype=dtype), torch.full((4,), 2.0, device=device), 2.0))
            == 0
        )

    def test_equals_torch_distributions(self, device):
        mean = torch.randn(3, 5, device=device, dtype=torch.float64)
        std = torch.rand(3, 5, device=device, dtype=torch.float64) + 0.1
        posterior = torch.distributions.Normal(mean, std)
        prior = torch.distributions.Normal(torch.zeros_like(mean), torch.full_like(mean, 0.7))
        want = torch.distributions.kl_divergence(posterior, prior).sum()
        torch.testing.assert_close(gaussian_kl(mean, std, 0.7), want)

    def test_exception(self):
        with pytest.raises(ValueError, match="prior_std must be > 0.0, got 0.0"):
            gaussian_kl(torch.zeros(1), torch.ones(1), 0.0)


class TestVariationalConv1x1:
    def test_smoke(self, device, dtype):
        layer = VariationalConv1x1(3, 4).to(device, dtype)
        out = layer(torch.rand(1, 3, 5, 6, device=device, dtype=dtype))
        assert out.device.type == device.type and out.dtype == dtype and torch.isfinite(out).all()
        assert layer.kl().dtype == dtype and "3, 4, prior_std=1.0" in repr(layer)

    @pytest.mark.parametrize("batch", [1, 4])
    @pytest.mark.parametrize(("height", "width"), [(1, 1), (6, 5), (3, 17)])
    @pytest.mark.parametrize(("cin", "cout"), [(1, 1), (3, 7)])
    @pytest.mark.parametrize("mode", ["sample", "mean"])
    def test_cardinality(self, batch, height, width, cin, cout, mode, device, dtype):
        layer = VariationalConv1x1(cin, cout).to(device, dtype)
        layer.mode = mode
        assert layer(torch.rand(batch, cin, height, width, device=device, dtype=dtype)).shape == (
            batch,
            cout,
            height,
            width,
        )

    def test_modes(self, device):
        layer = VariationalConv1x1(3, 4, init_std=0.5).to(device)
        x = torch.rand(2, 3, 6, 5, device=device)
        layer.train()
        assert not torch.allclose(layer(x), layer(x))
        layer.eval()
        torch.testing.assert_close(layer(x), torch.nn.functional.conv2d(x, layer.weight_mu, layer.bias_mu))
        layer.mode = "sample"
        assert not torch.allclose(layer(x), layer(x))
        layer.mode = "mean"
        assert layer.train().sampling is False
        torch.testing.assert_close(layer(x), torch.nn.functional.conv2d(x, layer.weight_mu, layer.bias_mu))
        layer.mode = "nope"
        with pytest.raises(ValueError, match="mode"):
            layer(x)

    @torch.no_grad()
    def test_sample_statistics(self, device):
        # local reparameterisation: output variance = sigma_w^2 x^2 + sigma_b^2
        layer = VariationalConv1x1(1, 1, init_std=0.3).to(device).train()
        layer.weight_mu.fill_(2.0)
        x = torch.full((1, 1, 200, 200), 2.0, device=device)
        out = layer(x)
        assert abs(float(out.mean()) - 4.0) < 0.05
        expected_std = (0.3**2 * 4 + 0.3**2) ** 0.5
        assert abs(float(out.std()) - expected_std) < 0.02

    @torch.no_grad()
    def test_samples_differ_per_pixel(self, device):
        """One weight sample per output pixel (local reparameterisation), not one per batch."""
        layer = VariationalConv1x1(1, 1, bias=False, init_std=0.5).to(device).train()
        out = layer(torch.ones(1, 1, 4, 4, device=device))
        assert out.flatten().unique().numel() == 16

    def test_kl_closed_form(self):
        layer = VariationalConv1x1(2, 1, bias=False, prior_std=1.0)
        with torch.no_grad():
            layer.weight_mu.copy_(torch.tensor([0.5, -1.0]).view(1, 2, 1, 1))
            layer.weight_rho.fill_(torch.log(torch.expm1(torch.tensor(0.5))))
        sigma = 0.5
        expected = sum(-torch.log(torch.tensor(sigma)) + (sigma**2 + m**2) / 2 - 0.5 for m in (0.5, -1.0))
        torch.testing.assert_close(layer.kl(), expected)

    def test_kl_counts_the_bias_and_the_prior(self, device):
        layer = VariationalConv1x1(3, 2, prior_std=0.5, init_std=0.2).to(device).double()
        posterior = torch.distributions.Normal(
            torch.cat([layer.weight_mu.flatten(), layer.bias_mu]),
            F.softplus(torch.cat([layer.weight_rho.flatten(), layer.bias_rho])),
        )
        prior = torch.distributions.Normal(torch.zeros(8, device=device, dtype=torch.float64), 0.5)
        torch.testing.assert_close(layer.kl(), torch.distributions.kl_divergence(posterior, prior).sum())

    def test_no_bias(self):
        layer = VariationalConv1x1(3, 2, bias=False).eval()
        assert layer.bias_mu is None and layer.bias_rho is None
        assert sorted(n for n, _ in layer.named_parameters()) == ["weight_mu", "weight_rho"]
        torch.testing.assert_close(layer(torch.zeros(1, 3, 2, 2)), torch.zeros(1, 2, 2, 2))

    def test_exception(self):
        layer = VariationalConv1x1(2, 2)
        with pytest.raises(ValueError, match="prior_std"):
            VariationalConv1x1(2, 2, prior_std=0.0)
        with pytest.raises(ValueError, match="init_std must be > 0.0, got 0"):
            VariationalConv1x1(2, 2, init_std=0)
        with pytest.raises(ValueError, match="in_channels must be >= 1, got 0"):
            VariationalConv1x1(0, 2)
        with pytest.raises(ValueError, match=r"x must have shape \(B, 2, H, W\), got \(1, 3, 4, 4\)"):
            layer(torch.rand(1, 3, 4, 4))
        with pytest.raises(TypeError, match="x must be a floating-point tensor"):
            layer(torch.zeros(1, 2, 4, 4, dtype=torch.int32))
        layer.mode = "Sample"
        with pytest.raises(ValueError, match="mode must be 'sample', 'mean' or None, got 'Sample'"):
            layer(torch.rand(1, 2, 4, 4))

    def test_gradcheck(self, device):
        layer = VariationalConv1x1(2, 2).to(device).double().eval()
        x = torch.rand(1, 2, 3, 3, device=device, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(layer, (x,))

    def test_gradcheck_sampling(self, device):
        """Through the reparameterised sample, to the input and to both weight parameters."""
        layer = VariationalConv1x1(2, 2, init_std=0.3).to(device).double().train()
        x = torch.rand(1, 2, 3, 3, device=device, dtype=torch.float64, requires_grad=True)
        mu = layer.weight_mu.detach().clone().requires_grad_(True)
        rho = layer.weight_rho.detach().clone().requires_grad_(True)

        def sample(x, mu, rho):
            torch.manual_seed(1)  # the same noise at every evaluation
            return torch.func.functional_call(layer, {"weight_mu": mu, "weight_rho": rho}, (x,))

        assert torch.autograd.gradcheck(sample, (x, mu, rho))

    def test_dynamo(self, device, dtype, torch_optimizer):
        layer = VariationalConv1x1(3, 4).to(device, dtype).eval()
        compiled = torch_optimizer(layer, fullgraph=True)
        x = torch.rand(2, 3, 5, 6, device=device, dtype=dtype)
        torch.testing.assert_close(compiled(x), layer(x))
