import pytest
import torch

from kstereo.matching import HierarchicalZNCCMatcher
from kstereo.matching.subpixel import cost_interpolation, image_interpolation

METHODS = ["parabola", "equiangular", "gaussian"]


def fractional_pair(shift=7.3, height=40, width=120, seed=0):
    """Smooth random texture, right view sampled at x - shift by linear interpolation."""
    g = torch.Generator().manual_seed(seed)
    coarse = torch.rand(1, 1, height, width // 2 + 16, generator=g)
    signal = torch.nn.functional.interpolate(coarse, size=(height, 2 * (width // 2 + 16)), mode="bicubic")
    xs = torch.arange(width, dtype=torch.float32) + 12

    def sample(pos):
        lo = pos.floor().long()
        frac = pos - lo
        return signal[..., lo] * (1 - frac) + signal[..., lo + 1] * frac

    return sample(xs), sample(xs + shift)  # right(x - d) = left(x)


def peaked_volume(offset, method, radius=2, device="cpu", dtype=torch.float64):
    """Costs at k = -r..r of the curve each method fits exactly, peaking at ``offset`` (a number or an (H, W) map)."""
    offset = torch.as_tensor(offset, device=device, dtype=dtype)
    offset = offset.view(1, 1) if offset.dim() == 0 else offset
    k = torch.arange(-radius, radius + 1, device=device, dtype=dtype).view(-1, 1, 1)
    if method == "parabola":
        costs = 0.9 - 0.2 * (k - offset) ** 2
    elif method == "equiangular":
        costs = 0.9 - 0.3 * (k - offset).abs()
    else:  # a Gaussian of (1 + c) / 2
        costs = 2 * torch.exp(-0.5 * (k - offset) ** 2) - 1
    return costs.unsqueeze(0)


class TestCostInterpolation:
    @pytest.mark.parametrize("method", METHODS)
    def test_improves_on_integer(self, method):
        left, right = fractional_pair()
        match = HierarchicalZNCCMatcher(16, window=7, levels=1, radius=2)(left, right)
        refined = cost_interpolation(match.disparity, match.cost_volume, match.support, method)
        inner = (slice(None), slice(None), slice(4, -4), slice(24, -4))
        err_int = (match.disparity - 7.3)[inner].abs().mean()
        err_sub = (refined - 7.3)[inner].abs().mean()
        assert err_sub < 0.6 * err_int
        assert ((refined - match.disparity).abs() <= 0.5).all()

    @pytest.mark.parametrize("method", METHODS)
    @pytest.mark.parametrize("offset", [-0.4, 0.0, 0.3])
    def test_exact_on_its_own_curve(self, method, offset, device, dtype):
        volume = peaked_volume(offset, method, device=device, dtype=dtype)
        d_raw = torch.full((1, 1, 1, 1), 10.0, device=device, dtype=dtype)
        refined = cost_interpolation(d_raw, volume, torch.ones_like(volume), method)
        torch.testing.assert_close(refined, d_raw + offset)

    @pytest.mark.parametrize("batch", [1, 3])
    @pytest.mark.parametrize(("height", "width"), [(1, 1), (4, 7)])
    @pytest.mark.parametrize("radius", [1, 3])
    def test_cardinality(self, batch, height, width, radius, device, dtype):
        volume = torch.rand(batch, 2 * radius + 1, height, width, device=device, dtype=dtype)
        d_raw = torch.randint(0, 9, (batch, 1, height, width), device=device).to(dtype)
        refined = cost_interpolation(d_raw, volume, torch.ones_like(volume))
        assert refined.shape == d_raw.shape and refined.dtype == dtype and refined.device.type == device.type
        assert ((refined - d_raw).abs() <= 0.5).all()

    @pytest.mark.parametrize("method", METHODS)
    def test_integer_kept_without_a_usable_peak(self, method, device):
        d_raw = torch.full((1, 1, 1, 4), 5.0, device=device, dtype=torch.float64)
        volume = peaked_volume(0.3, method, device=device).expand(1, 5, 1, 4).clone()
        support = torch.ones_like(volume)
        support[0, 1, 0, 0] = 0  # the left neighbour lies outside [0, max_disparity]
        support[0, 3, 0, 1] = 0  # the right one
        volume[0, 2, 0, 2] = 0.0  # the centre is no maximum
        refined = cost_interpolation(d_raw, volume, support, method)
        assert torch.equal(refined[..., :3], d_raw[..., :3])
        torch.testing.assert_close(refined[..., 3], d_raw[..., 3] + 0.3)  # the untouched pixel is refined

    def test_a_flat_top_gives_half_a_pixel(self, device):
        d_raw = torch.zeros(1, 1, 1, 1, device=device, dtype=torch.float64)
        # a flat top on the right: the parabola's vertex halfway to the neighbour, the largest offset
        volume = torch.tensor([0.0, 0.5, 1.0, 1.0, 0.0], device=device, dtype=torch.float64).view(1, 5, 1, 1)
        assert float(cost_interpolation(d_raw, volume, torch.ones_like(volume))) == 0.5

    def test_bad_volume(self):
        with pytest.raises(ValueError, match="odd number"):
            cost_interpolation(torch.zeros(1, 1, 2, 2), torch.zeros(1, 2, 2, 2), torch.ones(1, 2, 2, 2))
        with pytest.raises(ValueError, match="method"):
            cost_interpolation(torch.zeros(1, 1, 2, 2), torch.zeros(1, 3, 2, 2), torch.ones(1, 3, 2, 2), "cubic")

    def test_exception(self):
        d, v = torch.zeros(1, 1, 2, 2), torch.rand(1, 5, 2, 2)
        with pytest.raises(ValueError, match=r"disparity must have shape \(B, 1, H, W\), got \(1, 2, 2, 2\)"):
            cost_interpolation(torch.zeros(1, 2, 2, 2), v, torch.ones_like(v))
        with pytest.raises(ValueError, match=r"support must have shape \(1, 5, 2, 2\), got \(1, 3, 2, 2\)"):
            cost_interpolation(d, v, torch.ones(1, 3, 2, 2))
        with pytest.raises(ValueError, match=r"cost_volume needs an odd number >= 3 of channels \(2r\+1\), got 1"):
            cost_interpolation(d, v[:, :1], torch.ones(1, 1, 2, 2))
        with pytest.raises(TypeError, match="cost_volume must be a floating-point tensor"):
            cost_interpolation(d, v.long(), torch.ones_like(v))
        with pytest.raises(ValueError, match=r"method must be one of \('parabola', 'equiangular', 'gaussian'\)"):
            cost_interpolation(d, v, torch.ones_like(v), "Parabola")

    @pytest.mark.parametrize("shape", [(1, 1, 1, 1), (2, 1, 4, 4)])
    def test_disparity_must_match_the_volume(self, shape):
        volume = torch.rand(2, 5, 3, 3)
        with pytest.raises(ValueError, match="disparity"):
            cost_interpolation(torch.zeros(shape), volume, torch.ones_like(volume))

    def test_shape_mismatch_names_both_shapes(self):
        volume = torch.rand(2, 5, 3, 3)
        match = r"disparity \(1, 1, 1, 1\) must match the cost volume's B, H, W \(2, 5, 3, 3\)"
        with pytest.raises(ValueError, match=match):
            cost_interpolation(torch.zeros(1, 1, 1, 1), volume, torch.ones_like(volume))

    @pytest.mark.parametrize("method", METHODS)
    def test_gradcheck(self, method, device):
        # peaks well inside (-0.5, 0.5): away from the clamp and from the peak test's switch
        volume = peaked_volume(torch.tensor([[-0.3, 0.1], [0.25, -0.05]]), method, device=device)
        volume = (volume + 0.01 * torch.rand_like(volume)).requires_grad_(True)
        d_raw = torch.full((1, 1, 2, 2), 3.0, device=device, dtype=torch.float64)
        support = torch.ones_like(volume)
        assert torch.autograd.gradcheck(lambda v: cost_interpolation(d_raw, v, support, method), (volume,))

    def test_dynamo(self, device, dtype, torch_optimizer):
        compiled = torch_optimizer(cost_interpolation, fullgraph=True)
        volume = torch.rand(2, 5, 4, 6, device=device, dtype=dtype)
        d_raw = torch.randint(0, 9, (2, 1, 4, 6), device=device).to(dtype)
        support = (torch.rand_like(volume) > 0.2).to(dtype)
        for method in METHODS:
            torch.testing.assert_close(
                compiled(d_raw, volume, support, method), cost_interpolation(d_raw, volume, support, method)
            )


class TestImageInterpolation:
    def test_is_accurate(self):
        left, right = fractional_pair(shift=7.3)
        match = HierarchicalZNCCMatcher(16, window=7, levels=1, radius=2)(left, right)
        refined = image_interpolation(left, right, match.disparity, window=7)
        err = (refined - 7.3)[..., 4:-4, 24:-4].abs().mean()
        assert err < 0.08, float(err)

    @pytest.mark.parametrize(("batch", "channels", "height", "width"), [(1, 1, 1, 8), (2, 3, 9, 13)])
    def test_cardinality(self, batch, channels, height, width, device, dtype):
        left = torch.rand(batch, channels, height, width, device=device, dtype=dtype)
        d_raw = torch.randint(0, 4, (batch, 1, height, width), device=device).to(dtype)
        refined = image_interpolation(left, torch.rand_like(left), d_raw, window=3)
        assert refined.shape == d_raw.shape and refined.dtype == dtype and refined.device.type == device.type
        assert ((refined - d_raw).abs() <= 1).all()

    def test_neighbours_outside_the_range_are_not_used(self):
        row = torch.rand(1, 1, 1, 72, generator=torch.Generator().manual_seed(4)).repeat(1, 1, 9, 1)
        right = row[..., 8:60]
        left = 0.5 * (row[..., 4:56] + row[..., 3:55])  # the blend of right(x - 4) and right(x - 5): d = 4.5
        d_raw = torch.full((1, 1, 9, 52), 4.0)
        free = image_interpolation(left, right, d_raw, window=5)
        assert abs(float(free[0, 0, 4, 30]) - 4.5) < 0.05
        bounded = image_interpolation(left, right, d_raw, window=5, max_disparity=4)
        assert (bounded <= 4.0).all()  # d + 1 = 5 lies beyond max_disparity
        at_zero = image_interpolation(left, right, torch.zeros_like(d_raw), window=5)
        assert (at_zero >= 0).all()  # d - 1 = -1 is no disparity

    def test_exception(self):
        image = torch.rand(1, 1, 5, 9)
        with pytest.raises(ValueError, match=r"disparity \(1, 1, 5, 8\) must match the images' B, H, W \(1, 1, 5, 9\)"):
            image_interpolation(image, image, torch.zeros(1, 1, 5, 8))
        with pytest.raises(ValueError, match=r"disparity must have shape \(B, 1, H, W\), got \(1, 2, 5, 9\)"):
            image_interpolation(image, image, torch.zeros(1, 2, 5, 9))
        with pytest.raises(ValueError, match="left and right must have the same shape"):
            image_interpolation(image, image[..., :8], torch.zeros(1, 1, 5, 9))
        with pytest.raises(TypeError, match="left must be a floating-point tensor"):
            image_interpolation(image.long(), image.long(), torch.zeros(1, 1, 5, 9))

    @pytest.mark.parametrize(
        ("kwargs", "error", "match"),
        [
            ({"window": 4}, ValueError, "window must be odd, got 4"),
            ({"window": 0}, ValueError, "window must be >= 1, got 0"),
            ({"window": 3.0}, TypeError, "window must be an integer, got 3.0"),
            ({"max_disparity": -1}, ValueError, "max_disparity must be >= 0, got -1"),
        ],
    )
    def test_bad_settings_are_named(self, kwargs, error, match):
        image = torch.rand(1, 1, 5, 9)
        with pytest.raises(error, match=match):
            image_interpolation(image, image, torch.zeros(1, 1, 5, 9), **kwargs)

    def test_gradcheck(self, device):
        left = torch.rand(1, 1, 4, 10, device=device, dtype=torch.float64, requires_grad=True)
        right = torch.rand(1, 1, 4, 10, device=device, dtype=torch.float64)
        d_raw = torch.full((1, 1, 4, 10), 2.0, device=device, dtype=torch.float64)

        def refined(t):
            return image_interpolation(t, right, d_raw, window=3)

        # alpha is clamped to [0, 1] and the better side is picked: check where neither switch is near
        alpha = (refined(left) - d_raw).abs().detach()
        assert ((alpha > 0.05) & (alpha < 0.95)).any()
        assert torch.autograd.gradcheck(refined, (left,))

    def test_dynamo(self, device, dtype, torch_optimizer):
        left = torch.rand(1, 2, 6, 12, device=device, dtype=dtype)
        right = torch.rand_like(left)
        d_raw = torch.randint(0, 4, (1, 1, 6, 12), device=device).to(dtype)
        compiled = torch_optimizer(image_interpolation)
        torch.testing.assert_close(compiled(left, right, d_raw, 3), image_interpolation(left, right, d_raw, 3))
