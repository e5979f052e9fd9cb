import pytest
import torch

from kstereo.matching import HierarchicalZNCCMatcher
from kstereo.matching.subpixel import cost_interpolation, image_interpolation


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


@pytest.mark.parametrize("method", ["parabola", "equiangular", "gaussian"])
def test_cost_interpolation_improves_on_integer(method):
    left, right = fractional_pair()
    match = HierarchicalZNCCMatcher(16, window=7, levels=1, radius=2)(left, right)
    refined = cost_interpolation(match.disparity, match.cost_volume, match.support, method)
    inner = (slice(None), slice(None), slice(4, -4), slice(24, -4))
    err_int = (match.disparity - 7.3)[inner].abs().mean()
    err_sub = (refined - 7.3)[inner].abs().mean()
    assert err_sub < 0.6 * err_int
    assert ((refined - match.disparity).abs() <= 0.5).all()


def test_image_interpolation_is_accurate():
    left, right = fractional_pair(shift=7.3)
    match = HierarchicalZNCCMatcher(16, window=7, levels=1, radius=2)(left, right)
    refined = image_interpolation(left, right, match.disparity, window=7)
    err = (refined - 7.3)[..., 4:-4, 24:-4].abs().mean()
    assert err < 0.08, float(err)


def test_bad_volume():
    with pytest.raises(ValueError, match="odd number"):
        cost_interpolation(torch.zeros(1, 1, 2, 2), torch.zeros(1, 2, 2, 2), torch.ones(1, 2, 2, 2))
    with pytest.raises(ValueError, match="method"):
        cost_interpolation(torch.zeros(1, 1, 2, 2), torch.zeros(1, 3, 2, 2), torch.ones(1, 3, 2, 2), "cubic")
