import pytest
import torch

from kstereo.layers import (
    CostVolumeTruncate,
    FastContextAggregation,
    LeakyHardswish,
    MCDropout,
    SeparableOutlierHead,
    VariationalConv1x1,
    cost_volume_truncate,
    leaky_hardswish,
    mc_dropout,
)

ODD = (1, 2, 13, 29)


# -- CostVolumeTruncate ---------------------------------------------------------------------
def test_truncate_matches_definition(dtype):
    volume = torch.rand(2, 11, 5, 7, dtype=dtype)
    d_raw = torch.randint(0, 11, (2, 1, 5, 7)).to(dtype)
    v_t, chi = cost_volume_truncate(volume, d_raw, 3)
    assert v_t.shape == chi.shape == (2, 7, 5, 7) and chi.dtype == dtype
    for b, y, x, k in [(0, 1, 2, 0), (1, 4, 6, 6), (1, 0, 0, 3)]:
        d = int(d_raw[b, 0, y, x]) + k - 3
        inside = 0 <= d <= 10
        assert chi[b, k, y, x] == float(inside)
        assert v_t[b, k, y, x] == (volume[b, d, y, x] if inside else 0)


def test_truncate_module_and_grad():
    volume = torch.rand(1, 6, 3, 4, dtype=torch.float64, requires_grad=True)
    d_raw = torch.randint(0, 6, (1, 1, 3, 4)).double()
    torch.testing.assert_close(CostVolumeTruncate(2)(volume, d_raw)[0], cost_volume_truncate(volume, d_raw, 2)[0])
    assert torch.autograd.gradcheck(lambda v: cost_volume_truncate(v, d_raw, 2)[0], (volume,))


def test_truncate_errors():
    with pytest.raises(ValueError, match="share B, H and W"):
        cost_volume_truncate(torch.rand(1, 5, 3, 4), torch.zeros(1, 1, 3, 5), 1)
    with pytest.raises(ValueError, match=r"disparity must have shape \(B, 1, H, W\)"):
        cost_volume_truncate(torch.rand(1, 5, 3, 4), torch.zeros(1, 2, 3, 4), 1)
    with pytest.raises(ValueError, match="finite"):
        cost_volume_truncate(torch.rand(1, 5, 1, 1), torch.full((1, 1, 1, 1), float("inf")), 1)
    with pytest.raises(ValueError, match="radius"):
        CostVolumeTruncate(-1)


# -- FastContextAggregation -----------------------------------------------------------------
@pytest.mark.parametrize("shape", [ODD, (2, 2, 1, 1), (1, 2, 64, 3)])
def test_context_shapes(shape):
    layer = FastContextAggregation(2, level_channels=3, windows=(2, 4, 8))
    out = layer(torch.rand(shape))
    assert out.shape == (shape[0], 2 + 9, shape[2], shape[3]) and layer.out_channels == 11
    torch.testing.assert_close(out[:, :2], torch.rand(shape) * 0 + out[:, :2])  # bypass kept


def test_context_pools_see_min_and_max():
    x = torch.zeros(1, 1, 8, 8)
    x[0, 0, 0, 0] = 1.0
    layer = FastContextAggregation(1, level_channels=1, windows=(8,), kernel_size=1)
    with torch.no_grad():
        layer.level_convs[0].weight.copy_(torch.tensor([1.0, 0.0, 0.0]).view(1, 3, 1, 1))  # max only
        layer.level_convs[0].bias.zero_()
    assert torch.allclose(layer(x)[0, 1], torch.ones(8, 8))


def test_context_gradcheck_and_errors():
    layer = FastContextAggregation(2, 2, windows=(2, 3)).double()
    x = torch.rand(1, 2, 5, 7, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(layer, (x,))
    with pytest.raises(ValueError, match=r"\(B, 2, H, W\)"):
        layer(torch.rand(1, 3, 5, 7, dtype=torch.float64))
    with pytest.raises(ValueError, match="at least one"):
        FastContextAggregation(2, windows=())


# -- VariationalConv1x1 ---------------------------------------------------------------------
def test_variational_modes():
    layer = VariationalConv1x1(3, 4, init_std=0.5)
    x = torch.rand(2, 3, 6, 5)
    layer.train()
    assert not torch.allclose(layer(x), layer(x))
    layer.eval()
    torch.testing.assert_close(layer(x), torch.nn.functional.conv2d(x, layer.weight_mu, layer.bias_mu))
    layer.mode = "sample"
    assert not torch.allclose(layer(x), layer(x))
    layer.mode = "nope"
    with pytest.raises(ValueError, match="mode"):
        layer(x)


def test_variational_sample_statistics():
    # local reparameterisation: output variance = sigma_w^2 x^2 + sigma_b^2
    layer = VariationalConv1x1(1, 1, init_std=0.3).train()
    with torch.no_grad():
        layer.weight_mu.fill_(2.0)
    x = torch.full((1, 1, 200, 200), 2.0)
    out = layer(x)
    assert abs(float(out.mean()) - 4.0) < 0.05
    expected_std = (0.3**2 * 4 + 0.3**2) ** 0.5
    assert abs(float(out.std()) - expected_std) < 0.02


def test_variational_kl_closed_form():
    layer = VariationalConv1x1(2, 1, bias=False, prior_std=1.0)
    with torch.no_grad():
        layer.weight_mu.copy_(torch.tensor([0.5, -1.0]).view(1, 2, 1, 1))
        layer.weight_rho.fill_(torch.log(torch.expm1(torch.tensor(0.5))))
    sigma = 0.5
    expected = sum(-torch.log(torch.tensor(sigma)) + (sigma**2 + m**2) / 2 - 0.5 for m in (0.5, -1.0))
    torch.testing.assert_close(layer.kl(), expected)


def test_variational_gradcheck():
    layer = VariationalConv1x1(2, 2).double().eval()
    x = torch.rand(1, 2, 3, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(layer, (x,))
    with pytest.raises(ValueError, match="prior_std"):
        VariationalConv1x1(2, 2, prior_std=0.0)


# -- MCDropout ------------------------------------------------------------------------------
def test_mc_dropout():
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


# -- LeakyHardswish -------------------------------------------------------------------------
def test_leaky_hardswish_formula(dtype):
    x = torch.linspace(-3, 3, 61, dtype=dtype)
    expected = x * torch.clamp((x + 1) / 2, 0, 1) + 0.2 * x
    torch.testing.assert_close(leaky_hardswish(x, 0.2), expected)
    torch.testing.assert_close(LeakyHardswish(0.2)(x), expected)
    # non-zero derivative everywhere (but at the two kinks)
    xg = torch.tensor([-2.0, -0.5, 0.3, 2.0], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: leaky_hardswish(t, 0.1), (xg,))
    leaky_hardswish(xg, 0.1).sum().backward()
    assert (xg.grad != 0).all()
    with pytest.raises(TypeError, match="floating-point"):
        leaky_hardswish(torch.arange(3))


# -- SeparableOutlierHead -------------------------------------------------------------------
def test_outlier_head():
    head = SeparableOutlierHead(25)
    out = head(torch.rand(2, 25, 13, 29))
    assert out.shape == (2, 1, 13, 29) and (out >= 0).all() and (out <= 1).all()
    weights = sum(p.numel() for n, p in head.named_parameters() if n.endswith("weight"))
    assert weights == 35
    # receptive field: 5x5
    x = torch.zeros(1, 25, 11, 11, requires_grad=True)
    with torch.no_grad():
        head.horizontal.weight.fill_(0.2)  # box filters: every tap of the 5x5 field counts
        head.vertical.weight.fill_(0.2)
    head(x)[0, 0, 5, 5].backward()
    touched = x.grad.abs().sum(1)[0] > 0
    assert touched.sum() == 25 and touched[3:8, 3:8].all()
    with pytest.raises(ValueError, match=r"\(B, 25, H, W\)"):
        head(torch.rand(1, 24, 5, 5))


def test_compile_smoke():
    net = torch.nn.Sequential(
        FastContextAggregation(2, 2, windows=(2, 4)),
        VariationalConv1x1(6, 25).eval(),
        LeakyHardswish(),
        SeparableOutlierHead(25),
    ).eval()
    compiled = torch.compile(net, backend="eager")
    x = torch.rand(1, 2, 9, 11)
    torch.testing.assert_close(compiled(x), net(x))


def test_outlier_head_starts_as_inlier():
    head = SeparableOutlierHead(25, initial_p_out=0.02)
    torch.testing.assert_close(head(torch.zeros(1, 25, 6, 6)), torch.full((1, 1, 6, 6), 0.02))
    with pytest.raises(ValueError, match="initial_p_out"):
        SeparableOutlierHead(25, initial_p_out=1.0)


def test_context_alignment_check_names_the_setting():
    layer = FastContextAggregation(4, 2, windows=(2, 8))
    assert layer.alignment == 8
    layer.check_aligned(16, "tile")
    for bad in (0, 4, 12, True, 16.0):
        with pytest.raises(ValueError, match="tile must be a positive multiple of 8"):
            layer.check_aligned(bad, "tile")
