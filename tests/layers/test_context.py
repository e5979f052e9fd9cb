import pytest
import torch

from kstereo.layers import FastContextAggregation, min_max_avg_pool, upsample_level
from kstereo.layers.context import upsample_level_into

ODD = (1, 2, 13, 29)


class TestMinMaxAvgPool:
    @pytest.mark.parametrize(("shape", "window", "pooled"), [((2, 3, 8, 8), 2, (4, 4)), ((1, 1, 5, 7), 4, (2, 2))])
    def test_cardinality(self, shape, window, pooled, device, dtype):
        out = min_max_avg_pool(torch.rand(shape, device=device, dtype=dtype), window)
        assert out.shape == (shape[0], 3 * shape[1], *pooled) and out.dtype == dtype

    def test_partial_blocks_average_their_own_pixels(self, device, dtype):
        x = torch.arange(9, device=device, dtype=dtype).view(1, 1, 3, 3)
        high, mean, low = min_max_avg_pool(x, 2)[0]
        assert high.tolist() == [[4.0, 5.0], [7.0, 8.0]]
        assert mean.tolist() == [[2.0, 3.5], [6.5, 8.0]]  # the corner block holds one pixel
        assert low.tolist() == [[0.0, 2.0], [6.0, 8.0]]

    def test_exception(self):
        with pytest.raises(ValueError, match=r"x must have shape \(B, C, H, W\)"):
            min_max_avg_pool(torch.rand(3, 4), 2)
        with pytest.raises(TypeError, match="x must be a floating-point tensor"):
            min_max_avg_pool(torch.zeros(1, 1, 4, 4, dtype=torch.uint8), 2)
        with pytest.raises(ValueError, match="window must be >= 1, got 0"):
            min_max_avg_pool(torch.rand(1, 1, 4, 4), 0)
        with pytest.raises(TypeError, match="window must be an integer"):
            min_max_avg_pool(torch.rand(1, 1, 4, 4), 2.0)

    @pytest.mark.slow  # float64 gradcheck through every level
    def test_gradcheck(self, device):
        x = torch.rand(1, 2, 5, 7, device=device, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda t: min_max_avg_pool(t, 3), (x,))


class TestUpsampleLevel:
    @pytest.mark.parametrize("window", [1, 2, 8])
    def test_cardinality(self, window, device, dtype):
        out = upsample_level(torch.rand(2, 3, 4, 5, device=device, dtype=dtype), window)
        assert out.shape == (2, 3, 4 * window, 5 * window) and out.dtype == dtype

    def test_a_crop_upsamples_as_the_frame(self, device, dtype):
        """The exact factor: away from the crop's own border, a pixel does not depend on the frame size."""
        pooled = torch.rand(1, 2, 5, 9, device=device, dtype=dtype)
        window, start = 4, 3
        full = upsample_level(pooled, window)
        crop = upsample_level(pooled[..., start:], window)
        # bilinear, align_corners=False: the first window // 2 columns of the crop clamp at its edge
        torch.testing.assert_close(crop[..., window // 2 :], full[..., start * window + window // 2 :])


class TestUpsampleLevelInto:
    @pytest.mark.parametrize(
        ("window", "top", "rows", "width"),
        [(1, 0, 4, 5), (2, 1, 6, 9), (3, 2, 7, 8), (4, 3, 9, 13), (5, 0, 20, 23), (8, 0, 32, 40)],
    )
    def test_equals_upsample_level(self, window, top, rows, width, device, dtype):
        pooled = torch.rand(2, 4, 5, 3, device=device, dtype=dtype)  # (B, h, w, C)
        # a channel slice of a wider channels-last buffer: the fused refiner's use
        buffer = torch.full((2, rows, width, 7), float("nan"), device=device, dtype=dtype)
        upsample_level_into(pooled, window, top, buffer[..., 2:5])
        want = upsample_level(pooled.permute(0, 3, 1, 2), window)[..., top : top + rows, :width].permute(0, 2, 3, 1)
        torch.testing.assert_close(buffer[..., 2:5], want)
        assert buffer[..., :2].isnan().all() and buffer[..., 5:].isnan().all()  # the rest untouched

    def test_one_coarse_row_and_column(self, dtype):
        pooled = torch.rand(1, 1, 1, 2, dtype=dtype)
        out = torch.empty(1, 3, 3, 2, dtype=dtype)
        upsample_level_into(pooled, 3, 0, out)
        torch.testing.assert_close(out, pooled.expand(1, 3, 3, 2))  # edges replicated: constant

    def test_exception(self):
        pooled = torch.rand(1, 2, 3, 4)
        with pytest.raises(ValueError, match=r"out must be \(B, R, W, C\) = \(1, R, W, 4\)"):
            upsample_level_into(pooled, 2, 0, torch.empty(1, 4, 6, 3))
        with pytest.raises(ValueError, match=r"of torch.float32, got \(1, 4, 6, 4\) of torch.float64"):
            upsample_level_into(pooled, 2, 0, torch.empty(1, 4, 6, 4, dtype=torch.float64))
        with pytest.raises(ValueError, match=r"pooled must have shape \(B, h, w, C\)"):
            upsample_level_into(pooled[0], 2, 0, torch.empty(1, 4, 6, 4))
        with pytest.raises(TypeError, match="pooled must be a floating-point tensor"):
            upsample_level_into(pooled.long(), 2, 0, torch.empty(1, 4, 6, 4))
        with pytest.raises(ValueError, match="window must be >= 1, got 0"):
            upsample_level_into(pooled, 0, 0, torch.empty(1, 4, 6, 4))
        with pytest.raises(ValueError, match="top must be >= 0, got -1"):
            upsample_level_into(pooled, 2, -1, torch.empty(1, 4, 6, 4))
        with pytest.raises(ValueError, match="rows 1..5 and width 6 must lie inside the upsampled 4x6"):
            upsample_level_into(pooled, 2, 1, torch.empty(1, 4, 6, 4))
        with pytest.raises(ValueError, match="width 7 must lie inside"):
            upsample_level_into(pooled, 2, 0, torch.empty(1, 4, 7, 4))


class TestFastContextAggregation:
    def test_smoke(self, device, dtype):
        layer = FastContextAggregation(2, level_channels=3, windows=(2, 4)).to(device, dtype)
        out = layer(torch.rand(1, 2, 9, 11, device=device, dtype=dtype))
        assert out.device.type == device.type and out.dtype == dtype and torch.isfinite(out).all()
        assert layer.out_channels == 8 and "windows=(2, 4)" in repr(layer)

    @pytest.mark.parametrize("shape", [ODD, (2, 2, 1, 1), (1, 2, 64, 3)])
    def test_cardinality(self, shape, device, dtype):
        layer = FastContextAggregation(2, level_channels=3, windows=(2, 4, 8)).to(device, dtype)
        x = torch.rand(shape, device=device, dtype=dtype)
        out = layer(x)
        assert out.shape == (shape[0], 2 + 9, shape[2], shape[3]) and layer.out_channels == 11
        assert torch.equal(out[:, :2], x)  # bypass kept: the input itself leads the output

    @pytest.mark.parametrize(
        ("channels", "level_channels", "windows"), [(1, 1, (8,)), (5, 2, (2, 3, 16)), (3, 8, (4,))]
    )
    def test_out_channels(self, channels, level_channels, windows, device):
        layer = FastContextAggregation(channels, level_channels, windows).to(device)
        out = layer(torch.rand(2, channels, 7, 10, device=device))
        assert out.shape[1] == layer.out_channels == channels + len(windows) * level_channels

    def test_levels_follow_the_input_not_a_constant(self, device):
        layer = FastContextAggregation(2, level_channels=3, windows=(2, 4)).to(device)
        x = torch.rand(1, 2, 8, 8, device=device)
        assert not torch.allclose(layer(x)[:, 2:], layer(x.flip(-1))[:, 2:])

    def test_pools_see_min_and_max(self, device):
        x = torch.zeros(1, 1, 8, 8, device=device)
        x[0, 0, 0, 0] = 1.0
        layer = FastContextAggregation(1, level_channels=1, windows=(8,), kernel_size=1).to(device)

        def only(statistic):  # the level's convolution reads one of (max, avg, min)
            weight = torch.zeros(3, device=device)
            weight[statistic] = 1.0
            with torch.no_grad():
                layer.level_convs[0].weight.copy_(weight.view(1, 3, 1, 1))
                layer.level_convs[0].bias.zero_()
            return layer(x)[0, 1]

        assert torch.allclose(only(0), torch.ones(8, 8, device=device))  # max only
        torch.testing.assert_close(only(1), torch.full((8, 8), 1 / 64, device=device))  # average
        assert torch.equal(only(2), torch.zeros(8, 8, device=device))  # min

    def test_exception(self):
        layer = FastContextAggregation(2, 2, windows=(2, 3))
        with pytest.raises(ValueError, match=r"\(B, 2, H, W\)"):
            layer(torch.rand(1, 3, 5, 7))
        with pytest.raises(ValueError, match=r"x must have shape \(B, 2, H, W\), got \(2, 5, 7\)"):
            layer(torch.rand(2, 5, 7))
        with pytest.raises(TypeError, match="x must be a floating-point tensor"):
            layer(torch.zeros(1, 2, 5, 7, dtype=torch.uint8))
        with pytest.raises(ValueError, match="at least one"):
            FastContextAggregation(2, windows=())
        with pytest.raises(ValueError, match="each pool window must be >= 1, got 0"):
            FastContextAggregation(2, windows=(2, 0))
        with pytest.raises(ValueError, match="kernel_size must be odd, got 2"):
            FastContextAggregation(2, kernel_size=2)
        with pytest.raises(ValueError, match="in_channels must be >= 1, got 0"):
            FastContextAggregation(0)
        with pytest.raises(TypeError, match="level_channels must be an integer"):
            FastContextAggregation(2, level_channels=2.5)

    def test_alignment_check_names_the_setting(self):
        layer = FastContextAggregation(4, 2, windows=(2, 8))
        assert layer.alignment == 8
        layer.check_aligned(16, "tile")
        for bad in (0, 4, 12, True, 16.0):
            with pytest.raises(ValueError, match="tile must be a positive multiple of 8"):
                layer.check_aligned(bad, "tile")

    def test_gradcheck(self, device):
        layer = FastContextAggregation(2, 2, windows=(2, 3)).to(device).double()
        x = torch.rand(1, 2, 5, 7, device=device, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(layer, (x,))

    def test_dynamo(self, device, dtype, torch_optimizer):
        layer = FastContextAggregation(2, 2, windows=(2, 4)).to(device, dtype)
        compiled = torch_optimizer(layer, fullgraph=True)
        x = torch.rand(2, 2, 9, 11, device=device, dtype=dtype)
        torch.testing.assert_close(compiled(x), layer(x))

    @pytest.mark.parametrize("kernel_size", [1, 3, 5])
    def test_bit_identical_to_replicate_padded_convolutions(self, kernel_size, dtype):
        # the level convolutions were nn.Conv2d(padding_mode="replicate"); the explicit edge
        # padding gives the same outputs (the shipped refiner uses kernel_size=1)
        layer = FastContextAggregation(3, 4, windows=(2, 4, 8), kernel_size=kernel_size).to(dtype)
        x = torch.rand(2, 3, 19, 27, dtype=dtype)
        levels = [x]
        for window, conv in zip(layer.windows, layer.level_convs, strict=True):
            old = torch.nn.Conv2d(9, 4, kernel_size, padding=kernel_size // 2, padding_mode="replicate").to(dtype)
            old.load_state_dict(conv.state_dict())
            levels.append(upsample_level(old(min_max_avg_pool(x, window)), window)[..., :19, :27])
        assert torch.equal(layer(x), torch.cat(levels, 1))

    def test_dynamo_training_step(self, torch_optimizer):
        layer = FastContextAggregation(2, 2, windows=(2, 4), kernel_size=3)
        compiled = torch_optimizer(layer, fullgraph=True)
        x = torch.rand(2, 2, 9, 11, requires_grad=True)
        compiled(x).square().sum().backward()
        got = [x.grad] + [p.grad for p in layer.parameters()]
        want = torch.autograd.grad(layer(x).square().sum(), [x, *layer.parameters()])
        for g, w in zip(got, want, strict=True):
            torch.testing.assert_close(g, w)
