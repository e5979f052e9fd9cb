import pytest
import torch
import torch.nn.functional as F

from kstereo.layers import FastContextAggregation, LeakyHardswish, SeparableOutlierHead, VariationalConv1x1


def scrambled(head: SeparableOutlierHead) -> SeparableOutlierHead:
    """Random weights everywhere: the initial head has identity spatial filters, which would hide mistakes."""
    with torch.no_grad():
        for p in head.parameters():
            p.normal_(0.0, 0.5)
    return head


class TestSeparableOutlierHead:
    def test_smoke(self, device, dtype):
        head = SeparableOutlierHead(25).to(device, dtype)
        out = head(torch.rand(1, 25, 6, 7, device=device, dtype=dtype))
        assert out.device.type == device.type and out.dtype == dtype

    @pytest.mark.parametrize("batch", [1, 3])
    @pytest.mark.parametrize(("height", "width"), [(1, 1), (13, 29), (4, 2)])
    @pytest.mark.parametrize(("channels", "kernel_size"), [(25, 5), (4, 3), (1, 7)])
    def test_cardinality(self, batch, height, width, channels, kernel_size, device, dtype):
        head = scrambled(SeparableOutlierHead(channels, kernel_size)).to(device, dtype)
        out = head(torch.rand(batch, channels, height, width, device=device, dtype=dtype))
        assert out.shape == (batch, 1, height, width) and (out >= 0).all() and (out <= 1).all()
        weights = sum(p.numel() for n, p in head.named_parameters() if n.endswith("weight"))
        assert weights == channels + 2 * kernel_size

    def test_outlier_head(self):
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

    def test_starts_as_inlier(self):
        head = SeparableOutlierHead(25, initial_p_out=0.02)
        torch.testing.assert_close(head(torch.zeros(1, 25, 6, 6)), torch.full((1, 1, 6, 6), 0.02))
        with pytest.raises(ValueError, match="initial_p_out"):
            SeparableOutlierHead(25, initial_p_out=1.0)

    def test_starts_as_a_1x1_head(self, device):
        head = SeparableOutlierHead(25).to(device)
        x = torch.rand(2, 25, 7, 9, device=device)
        torch.testing.assert_close(head(x), torch.sigmoid(head.reduce(x)))

    def test_equals_the_convolutions(self, device, dtype):
        """The shifted multiply-adds equal 1xk then kx1 convolutions, and one kxk outer-product kernel."""
        head = scrambled(SeparableOutlierHead(6, kernel_size=5)).to(device, dtype)
        x = torch.rand(2, 6, 9, 11, device=device, dtype=dtype)
        logits = head.reduce(x)
        want = head.vertical(head.horizontal(logits))
        torch.testing.assert_close(head.spatial_filter(logits), want)
        kernel = head.vertical.weight.view(5, 1) * head.horizontal.weight.view(1, 5)
        torch.testing.assert_close(want, F.conv2d(logits, kernel.view(1, 1, 5, 5), padding=2))
        torch.testing.assert_close(head(x), torch.sigmoid(want))

    def test_return_logits(self, device, dtype):
        head = scrambled(SeparableOutlierHead(25)).to(device, dtype)
        logits = scrambled(SeparableOutlierHead(25, return_logits=True)).to(device, dtype)
        logits.load_state_dict(head.state_dict())
        x = torch.rand(1, 25, 6, 7, device=device, dtype=dtype)
        out = logits(x)
        assert (out < 0).any() or (out > 1).any()  # not squashed
        torch.testing.assert_close(torch.sigmoid(out), head(x))

    def test_exception(self):
        head = SeparableOutlierHead(25)
        with pytest.raises(ValueError, match=r"features must have shape \(B, 25, H, W\), got \(1, 24, 5, 5\)"):
            head(torch.rand(1, 24, 5, 5))
        with pytest.raises(ValueError, match=r"features must have shape \(B, 25, H, W\), got \(25, 5, 5\)"):
            head(torch.rand(25, 5, 5))
        with pytest.raises(TypeError, match="features must be a floating-point tensor"):
            head(torch.zeros(1, 25, 5, 5, dtype=torch.uint8))
        with pytest.raises(ValueError, match="kernel_size must be odd, got 4"):
            SeparableOutlierHead(25, kernel_size=4)
        with pytest.raises(ValueError, match=r"initial_p_out must be in \(0, 1\), got 1.0"):
            SeparableOutlierHead(25, initial_p_out=1.0)
        with pytest.raises(ValueError, match="initial_p_out must be > 0.0, got 0.0"):
            SeparableOutlierHead(25, initial_p_out=0.0)
        with pytest.raises(ValueError, match="in_channels must be >= 1, got 0"):
            SeparableOutlierHead(0)

    def test_gradcheck(self, device):
        head = scrambled(SeparableOutlierHead(3, kernel_size=3)).to(device).double()
        x = torch.rand(1, 3, 5, 6, device=device, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(head, (x,))
        # and to the spatial taps, which the fast path reads by index
        taps = head.horizontal.weight.detach().clone().requires_grad_(True)
        assert torch.autograd.gradcheck(
            lambda t: torch.func.functional_call(head, {"horizontal.weight": t}, (x.detach(),)), (taps,)
        )

    def test_dynamo(self, device, dtype, torch_optimizer):
        head = scrambled(SeparableOutlierHead(25)).to(device, dtype)
        compiled = torch_optimizer(head, fullgraph=True)
        x = torch.rand(2, 25, 9, 11, device=device, dtype=dtype)
        torch.testing.assert_close(compiled(x), head(x))

    def test_dynamo_after_the_other_layers(self, torch_optimizer):
        net = torch.nn.Sequential(
            FastContextAggregation(2, 2, windows=(2, 4)),
            VariationalConv1x1(6, 25).eval(),
            LeakyHardswish(),
            SeparableOutlierHead(25),
        ).eval()
        compiled = torch_optimizer(net)
        x = torch.rand(1, 2, 9, 11)
        torch.testing.assert_close(compiled(x), net(x))


def test_calibration_is_a_platt_map_on_the_logit():
    torch.manual_seed(0)
    plain = SeparableOutlierHead(25, return_logits=True)
    calibrated = SeparableOutlierHead(25, calibration=(2.0, -0.5))
    calibrated.load_state_dict(plain.state_dict())
    x = torch.rand(1, 25, 6, 7)
    torch.testing.assert_close(calibrated(x), torch.sigmoid(2.0 * plain(x) - 0.5))
    assert plain.calibration == (1.0, 0.0) and "calibration=(2.0, -0.5)" in repr(calibrated)
    with pytest.raises(ValueError, match="calibration scale must be > 0.0"):
        SeparableOutlierHead(25, calibration=(-1.0, 0.0))
