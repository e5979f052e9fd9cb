import pytest
import torch

from kstereo.matching import HierarchicalZNCCMatcher, zncc_cost_volume


def shifted_pair(height=64, width=160, disparity=23, seed=0, channels=1):
    g = torch.Generator().manual_seed(seed)
    base = torch.nn.functional.avg_pool2d(torch.rand(1, channels, height, width + 64, generator=g), 3, 1, 1)
    return base[..., 32 : 32 + width].contiguous(), base[..., 32 + disparity : 32 + disparity + width].contiguous()


def two_plane_pair(seed=0):
    """Textured pair with two fronto-parallel planes (disparities 12 and 30)."""
    left_a, right_a = shifted_pair(disparity=12, seed=seed)
    left_b, right_b = shifted_pair(disparity=30, seed=seed + 1)
    left = torch.cat([left_a[..., :80], left_b[..., 80:]], -1)
    right = torch.cat([right_a[..., :68], right_b[..., 68:]], -1)  # right(x - d) = left(x)
    return left, right


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_finds_shift(backend):
    left, right = shifted_pair(disparity=23)
    result = HierarchicalZNCCMatcher(48, window=5, levels=3, radius=2, backend=backend)(left, right)
    assert result.disparity.shape == (1, 1, 64, 160)
    assert result.cost_volume.shape == result.support.shape == (1, 5, 64, 160)
    assert (result.disparity[..., 30:] == 23).float().mean() > 0.99
    centre = result.cost_volume[:, 2]
    assert (centre >= result.cost_volume.max(1).values - 1e-6)[..., 30:].float().mean() > 0.99


def test_backends_agree():
    left, right = two_plane_pair()
    kwargs = dict(max_disparity=40, window=5, levels=3, radius=2)
    a = HierarchicalZNCCMatcher(**kwargs, backend="numba")(left, right)
    b = HierarchicalZNCCMatcher(**kwargs, backend="torch")(left, right)
    assert (a.disparity == b.disparity).float().mean() > 0.999
    same = (a.disparity == b.disparity).expand_as(a.cost_volume)
    torch.testing.assert_close(a.cost_volume[same], b.cost_volume[same], atol=1e-4, rtol=0)
    assert torch.equal(a.support, b.support)


def test_agrees_with_full_search():
    left, right = two_plane_pair(seed=3)
    result = HierarchicalZNCCMatcher(40, window=5, levels=3, radius=2)(left, right)
    full = zncc_cost_volume(left, right, 40, 5).argmax(1, keepdim=True).float()
    # x < 40: no match inside the right image; 76..100: half-occluded strip of the construction
    visible = torch.cat([(result.disparity == full)[..., 40:76], (result.disparity == full)[..., 100:]], -1)
    assert visible.float().mean() > 0.97, float(visible.float().mean())  # measured: 0.982


def test_support_and_truncation_at_range_edges():
    left, right = shifted_pair(disparity=0)
    result = HierarchicalZNCCMatcher(16, window=5, levels=2, radius=2)(left, right)
    # d_raw = 0: offsets -2 and -1 fall below 0
    inner = result.disparity[..., 10:-10, 10:-10] == 0
    assert inner.float().mean() > 0.99
    sup = result.support[..., 10:-10, 10:-10]
    assert (sup[:, :2][inner.expand(-1, 2, -1, -1)] == 0).all()
    assert (result.cost_volume[result.support == 0] == 0).all()


def test_odd_sizes_and_batch():
    left, right = torch.rand(2, 3, 37, 53), torch.rand(2, 3, 37, 53)
    result = HierarchicalZNCCMatcher(20, window=3, levels=3, radius=1)(left, right)
    assert result.disparity.shape == (2, 1, 37, 53)
    assert result.disparity.min() >= 0 and result.disparity.max() <= 20
    assert torch.equal(result.disparity, result.disparity.round())


def test_torch_path_is_differentiable():
    left, right = shifted_pair(height=24, width=48, disparity=5)
    left.requires_grad_(True)
    result = HierarchicalZNCCMatcher(12, window=3, levels=2, radius=1)(left, right)
    result.cost_volume.sum().backward()
    assert torch.isfinite(left.grad).all() and left.grad.abs().sum() > 0


def test_bad_settings():
    with pytest.raises(ValueError, match="window must be odd"):
        HierarchicalZNCCMatcher(16, window=4)
    with pytest.raises(ValueError, match="backend"):
        HierarchicalZNCCMatcher(16, backend="cuda")
    with pytest.raises(ValueError, match="smaller than the image width"):
        HierarchicalZNCCMatcher(64)(torch.rand(1, 1, 32, 64), torch.rand(1, 1, 32, 64))
    with pytest.raises(ValueError, match="fewer levels"):
        HierarchicalZNCCMatcher(8, levels=6)(torch.rand(1, 1, 16, 16), torch.rand(1, 1, 16, 16))
    with pytest.raises(ValueError, match="same shape"):
        HierarchicalZNCCMatcher(8)(torch.rand(1, 1, 16, 16), torch.rand(1, 1, 16, 18))
