import pytest
import torch

from kstereo.layers import CostVolumeTruncate, cost_volume_truncate


def volume_and_disparity(batch, num, height, width, device, dtype, low=0, high=None):
    volume = torch.rand(batch, num, height, width, device=device, dtype=dtype)
    high = num if high is None else high
    d_raw = torch.randint(low, high, (batch, 1, height, width), device=device).to(dtype)
    return volume, d_raw


class TestCostVolumeTruncate:
    def test_smoke(self, device, dtype):
        volume, d_raw = volume_and_disparity(1, 6, 3, 4, device, dtype)
        v_t, chi = CostVolumeTruncate(2)(volume, d_raw)
        assert v_t.device == chi.device == volume.device
        assert v_t.dtype == chi.dtype == dtype
        assert set(chi.unique().tolist()) <= {0.0, 1.0}
        assert "radius=2" in repr(CostVolumeTruncate(2))

    @pytest.mark.parametrize("batch", [1, 3])
    @pytest.mark.parametrize(("height", "width"), [(1, 1), (5, 7), (16, 3)])
    @pytest.mark.parametrize(("num", "radius"), [(1, 0), (11, 3), (4, 5)])
    def test_cardinality(self, batch, height, width, num, radius, device, dtype):
        volume, d_raw = volume_and_disparity(batch, num, height, width, device, dtype)
        v_t, chi = cost_volume_truncate(volume, d_raw, radius)
        assert v_t.shape == chi.shape == (batch, 2 * radius + 1, height, width)

    def test_matches_definition(self, device, dtype):
        volume, d_raw = volume_and_disparity(2, 11, 5, 7, device, dtype)
        v_t, chi = cost_volume_truncate(volume, d_raw, 3)
        assert v_t.shape == chi.shape == (2, 7, 5, 7) and chi.dtype == dtype
        for b, y, x, k in [(0, 1, 2, 0), (1, 4, 6, 6), (1, 0, 0, 3)]:
            d = int(d_raw[b, 0, y, x]) + k - 3
            inside = 0 <= d <= 10
            assert chi[b, k, y, x] == float(inside)
            assert v_t[b, k, y, x] == (volume[b, d, y, x] if inside else 0)

    def test_every_entry_matches_definition(self, device, dtype):
        # d_raw also outside [0, d_max]: the whole band may fall outside the volume
        volume, d_raw = volume_and_disparity(2, 6, 3, 4, device, dtype, low=-4, high=10)
        radius = 2
        v_t, chi = cost_volume_truncate(volume, d_raw, radius)
        want_v, want_chi = torch.zeros_like(v_t), torch.zeros_like(chi)
        for b in range(2):
            for y in range(3):
                for x in range(4):
                    for k in range(2 * radius + 1):
                        d = int(d_raw[b, 0, y, x]) + k - radius
                        if 0 <= d < 6:
                            want_v[b, k, y, x] = volume[b, d, y, x]
                            want_chi[b, k, y, x] = 1
        assert torch.equal(chi, want_chi) and torch.equal(v_t, want_v)

    def test_disparity_is_rounded_and_may_be_integer(self, device, dtype):
        volume = torch.arange(8, device=device, dtype=dtype).view(1, 8, 1, 1)
        as_int = cost_volume_truncate(volume, torch.full((1, 1, 1, 1), 3, device=device), 1)
        for fractional in (2.6, 3.4):
            rounded = cost_volume_truncate(volume, torch.full((1, 1, 1, 1), fractional, device=device, dtype=dtype), 1)
            assert rounded[0].flatten().tolist() == [2.0, 3.0, 4.0]
            torch.testing.assert_close(rounded, as_int)

    def test_exception(self):
        with pytest.raises(ValueError, match="share B, H and W"):
            cost_volume_truncate(torch.rand(1, 5, 3, 4), torch.zeros(1, 1, 3, 5), 1)
        with pytest.raises(ValueError, match="share B, H and W"):
            cost_volume_truncate(torch.rand(2, 5, 3, 4), torch.zeros(1, 1, 3, 4), 1)
        with pytest.raises(ValueError, match=r"disparity must have shape \(B, 1, H, W\)"):
            cost_volume_truncate(torch.rand(1, 5, 3, 4), torch.zeros(1, 2, 3, 4), 1)
        with pytest.raises(ValueError, match=r"volume must have shape \(B, D, H, W\), got \(5, 3, 4\)"):
            cost_volume_truncate(torch.rand(5, 3, 4), torch.zeros(1, 1, 3, 4), 1)
        with pytest.raises(TypeError, match="volume must be a torch.Tensor, got list"):
            cost_volume_truncate([[0.0]], torch.zeros(1, 1, 1, 1), 1)
        with pytest.raises(TypeError, match="volume must be a floating-point tensor"):
            cost_volume_truncate(torch.zeros(1, 5, 3, 4, dtype=torch.long), torch.zeros(1, 1, 3, 4), 1)
        with pytest.raises(ValueError, match="finite"):
            cost_volume_truncate(torch.rand(1, 5, 1, 1), torch.full((1, 1, 1, 1), float("inf")), 1)
        with pytest.raises(ValueError, match="disparity must be finite"):
            cost_volume_truncate(torch.rand(1, 5, 1, 1), torch.full((1, 1, 1, 1), float("nan")), 1)
        with pytest.raises(ValueError, match="radius must be >= 0, got -1"):
            cost_volume_truncate(torch.rand(1, 5, 1, 1), torch.zeros(1, 1, 1, 1), -1)
        with pytest.raises(ValueError, match="radius"):
            CostVolumeTruncate(-1)
        with pytest.raises(TypeError, match="radius must be an integer, got 1.5"):
            CostVolumeTruncate(1.5)

    def test_gradcheck(self, device):
        volume = torch.rand(1, 6, 3, 4, device=device, dtype=torch.float64, requires_grad=True)
        d_raw = torch.randint(0, 6, (1, 1, 3, 4), device=device).double()
        assert torch.autograd.gradcheck(lambda v: cost_volume_truncate(v, d_raw, 2)[0], (volume,))

    def test_gradient_reaches_only_the_kept_band(self, device):
        volume = torch.rand(2, 9, 4, 5, device=device, dtype=torch.float64, requires_grad=True)
        d_raw = torch.randint(-2, 11, (2, 1, 4, 5), device=device).double()
        cost_volume_truncate(volume, d_raw, 2)[0].sum().backward()
        disparities = torch.arange(9, device=device, dtype=torch.float64).view(1, -1, 1, 1)
        assert torch.equal(volume.grad, ((disparities - d_raw).abs() <= 2).double())

    def test_module_equals_function(self, device, dtype):
        volume, d_raw = volume_and_disparity(2, 6, 3, 4, device, dtype)
        got, want = CostVolumeTruncate(2)(volume, d_raw), cost_volume_truncate(volume, d_raw, 2)
        torch.testing.assert_close(got[0], want[0])
        torch.testing.assert_close(got[1], want[1])

    def test_dynamo(self, device, dtype, torch_optimizer):
        # fullgraph: the finiteness check of d_raw (a data-dependent branch) is skipped while compiling
        layer = CostVolumeTruncate(2)
        compiled = torch_optimizer(layer, fullgraph=True)
        volume, d_raw = volume_and_disparity(1, 6, 3, 4, device, dtype, low=-2, high=8)
        for got, want in zip(compiled(volume, d_raw), layer(volume, d_raw), strict=True):
            torch.testing.assert_close(got, want)
        volume.requires_grad_(True)
        compiled(volume, d_raw)[0].square().sum().backward()
        torch.testing.assert_close(volume.grad, torch.autograd.grad(layer(volume, d_raw)[0].square().sum(), volume)[0])
