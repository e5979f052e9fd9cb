import subprocess
import sys
import textwrap

import pytest
import torch

from kstereo.matching import HierarchicalZNCCMatcher, MatchResult, zncc_cost_volume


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


def assert_support_follows_disparity(result, max_disparity, radius):
    """chi_k = [0 <= d_raw + k <= max_disparity], and V^t is 0 wherever chi is."""
    offsets = torch.arange(-radius, radius + 1, device=result.disparity.device).view(1, -1, 1, 1)
    candidates = result.disparity + offsets
    want = ((candidates >= 0) & (candidates <= max_disparity)).to(result.support.dtype)
    assert torch.equal(result.support, want)
    assert (result.cost_volume[result.support == 0] == 0).all()


class TestHierarchicalZNCCMatcher:
    def test_smoke(self, device, dtype):
        left, right = (t.to(device, dtype) for t in shifted_pair(height=16, width=40, disparity=4))
        result = HierarchicalZNCCMatcher(8, window=3, levels=2, radius=1)(left, right)
        assert isinstance(result, MatchResult)
        for t in result:
            assert t.device.type == device.type and t.dtype == dtype
        assert "max_disparity=8, window=3, levels=2, radius=1, backend='auto'" in repr(
            HierarchicalZNCCMatcher(8, window=3, levels=2, radius=1)
        )

    @pytest.mark.parametrize("backend", ["numba", "torch"])
    @pytest.mark.parametrize(("batch", "height", "width"), [(1, 4, 9), (2, 37, 53)])
    @pytest.mark.parametrize(("levels", "radius"), [(1, 1), (3, 2)])
    def test_cardinality(self, backend, batch, height, width, levels, radius, dtype):
        left, right = torch.rand(batch, 2, height, width, dtype=dtype), torch.rand(batch, 2, height, width, dtype=dtype)
        result = HierarchicalZNCCMatcher(8, window=3, levels=levels, radius=radius, backend=backend)(left, right)
        assert result.disparity.shape == (batch, 1, height, width)
        assert result.cost_volume.shape == result.support.shape == (batch, 2 * radius + 1, height, width)
        assert all(t.dtype == dtype for t in result)
        assert result.disparity.min() >= 0 and result.disparity.max() <= 8
        assert_support_follows_disparity(result, 8, radius)

    @pytest.mark.parametrize("backend", ["numba", "torch"])
    def test_finds_shift(self, backend):
        left, right = shifted_pair(disparity=23)
        result = HierarchicalZNCCMatcher(48, window=5, levels=3, radius=2, backend=backend)(left, right)
        assert result.disparity.shape == (1, 1, 64, 160)
        assert result.cost_volume.shape == result.support.shape == (1, 5, 64, 160)
        assert (result.disparity[..., 30:] == 23).float().mean() > 0.99
        centre = result.cost_volume[:, 2]
        assert (centre >= result.cost_volume.max(1).values - 1e-6)[..., 30:].float().mean() > 0.99

    @pytest.mark.parametrize("levels", [1, 3])
    def test_backends_agree(self, levels):
        left, right = two_plane_pair()
        kwargs = dict(max_disparity=40, window=5, levels=levels, radius=2)
        a = HierarchicalZNCCMatcher(**kwargs, backend="numba")(left, right)
        b = HierarchicalZNCCMatcher(**kwargs, backend="torch")(left, right)
        assert (a.disparity == b.disparity).float().mean() > 0.999
        same = (a.disparity == b.disparity).expand_as(a.cost_volume)
        torch.testing.assert_close(a.cost_volume[same], b.cost_volume[same], atol=1e-4, rtol=0)
        assert torch.equal(a.support, b.support)

    @pytest.mark.slow  # batches of frames on both backends
    @pytest.mark.parametrize("backend", ["numba", "torch"])
    def test_frames_of_a_batch_are_independent(self, backend):
        left, right = two_plane_pair()
        pair = torch.cat([left, left.flip(-2) * 0.5]), torch.cat([right, right.flip(-2) * 0.5])
        matcher = HierarchicalZNCCMatcher(40, window=5, levels=3, radius=2, backend=backend)
        both, second = matcher(*pair), matcher(pair[0][1:], pair[1][1:])
        assert torch.equal(both.disparity[1:], second.disparity) and torch.equal(both.support[1:], second.support)
        torch.testing.assert_close(both.cost_volume[1:], second.cost_volume, atol=1e-6, rtol=0)

    @pytest.mark.parametrize(("channels", "disparities"), [(1, (12, 30)), (3, (3, 38))])
    def test_band_search_equals_candidate_kernel(self, channels, disparities):
        """The vectorised band search scores every candidate exactly as the per-candidate
        kernel does, at the image borders, the right image's left edge and a depth edge."""
        import numpy as np

        from kstereo.matching._zncc_band import band_search
        from kstereo.matching._zncc_kernel import window_stats, zncc_at_candidates

        left_a, right_a = shifted_pair(height=40, width=96, disparity=disparities[0], channels=channels)
        left_b, right_b = shifted_pair(height=40, width=96, disparity=disparities[1], seed=5, channels=channels)
        left = torch.cat([left_a[..., :48], left_b[..., 48:]], -1)[0].numpy()
        right = torch.cat([right_a[..., :40], right_b[..., 40:]], -1)[0].numpy()
        stats = (*window_stats(left, 2), *window_stats(right, 2))
        rng = np.random.default_rng(0)
        center = np.where(np.arange(96) < 48, disparities[0], disparities[1]) + rng.integers(-3, 4, (40, 96))
        best, volume, support, margin = band_search(left, right, center, 2, 40, 2, 1e-8, *stats, True, True, 3)
        band = center[None] + np.arange(-2, 3)[:, None, None]
        scores, _ = zncc_at_candidates(left, right, np.ascontiguousarray(band.clip(0, 40)), 2, 1e-8, *stats, 1)
        scores = np.where((band >= 0) & (band <= 40), scores, -np.inf)
        pick = scores.argmax(0)
        np.testing.assert_array_equal(best, np.take_along_axis(band, pick[None], 0)[0])
        taps = best[None] + np.arange(-2, 3)[:, None, None]
        want, _ = zncc_at_candidates(left, right, np.ascontiguousarray(taps.clip(0, 40)), 2, 1e-8, *stats, 1)
        np.testing.assert_array_equal(support, (taps >= 0) & (taps <= 40))
        np.testing.assert_allclose(volume, np.where(support, want, 0), atol=1e-6, rtol=0)
        assert (margin >= 0).all() and (margin <= 2).all()

    def test_band_search_slides_rows_that_share_their_bands(self):
        """Rows with the same centres as the row before (a finer level's pairs of rows, every row
        of the coarsest full search) slide their column products down: the same scores as the
        per-candidate kernel's."""
        import numpy as np

        from kstereo.matching._zncc_band import band_search
        from kstereo.matching._zncc_kernel import window_stats, zncc_at_candidates

        left, right = (t[0].numpy() for t in shifted_pair(height=40, width=96, disparity=12, channels=1))
        stats = (*window_stats(left, 2), *window_stats(right, 2))
        rng = np.random.default_rng(2)
        pairs = (12 + rng.integers(-3, 4, (20, 48))).repeat(2, 0).repeat(2, 1)  # pairs of equal rows
        for center in (pairs, np.full((40, 96), 20)):
            radius = 2 if center is pairs else 20
            best, volume, support, _ = band_search(left, right, center, radius, 40, 2, 1e-8, *stats, True, False, 3)
            band = center[None] + np.arange(-radius, radius + 1)[:, None, None]
            scores, _ = zncc_at_candidates(left, right, np.ascontiguousarray(band.clip(0, 40)), 2, 1e-8, *stats, 1)
            scores = np.where((band >= 0) & (band <= 40), scores, -np.inf)
            np.testing.assert_array_equal(best, np.take_along_axis(band, scores.argmax(0)[None], 0)[0])
            taps = best[None] + np.arange(-radius, radius + 1)[:, None, None]
            want, _ = zncc_at_candidates(left, right, np.ascontiguousarray(taps.clip(0, 40)), 2, 1e-8, *stats, 1)
            np.testing.assert_allclose(volume, np.where(support, want, 0), atol=1e-6, rtol=0)

    def test_band_search_without_margin_finds_the_same(self):
        """The finer levels skip the peak margin: the same disparity, volume and support, and an
        empty margin."""
        import numpy as np

        from kstereo.matching._zncc_band import band_search
        from kstereo.matching._zncc_kernel import window_stats

        left, right = (t[0].numpy() for t in shifted_pair(height=40, width=96, disparity=12, channels=1))
        stats = (*window_stats(left, 3), *window_stats(right, 3))
        center = 12 + np.random.default_rng(4).integers(-4, 5, (40, 96))
        with_margin = band_search(left, right, center, 3, 40, 3, 1e-8, *stats, True, True, 3)
        without = band_search(left, right, center, 3, 40, 3, 1e-8, *stats, True, False, 3)
        for a, b in zip(with_margin[:3], without[:3], strict=True):
            np.testing.assert_array_equal(a, b)
        assert with_margin[3].shape == (40, 96) and (with_margin[3] > 0).any()
        assert without[3].shape == (0, 0)

    @pytest.mark.parametrize("channels", [1, 3])
    def test_partial_windows_equal_the_overlap_reference(self, channels):
        """Every window that leaves an image (borders, right windows past the right image's left
        edge) as the reference sums it, even beside strong 16-bit texture elsewhere in the row:
        its sums must not cancel against the rest of the row's."""
        import numpy as np

        from kstereo.matching._zncc_band import _row_columns, _zncc_partial
        from kstereo.matching._zncc_kernel import _zncc_overlap

        rng = np.random.default_rng(1)
        height, width, half, d_max = 9, 40, 2, 12
        left = np.empty((channels, height, width), np.float32)
        left[..., :30] = rng.integers(0, 65536, (channels, height, 30)) - 32767.6  # centred, not integers
        left[..., 30:] = rng.random((channels, height, 10)).astype(np.float32) * 0.5 + 0.37  # nearly flat
        right = np.ascontiguousarray(np.roll(left, -2, 2) + rng.random(left.shape).astype(np.float32) * 0.1)
        columns = np.empty((4, width))
        partial = (columns, np.empty((d_max + 1, width)), np.full((d_max + 1, width), -1, np.int64))
        worst = 0.0
        for y in range(height):
            _row_columns(left, right, y, half, columns)
            for x in range(width):
                for d in range(min(d_max, x + half) + 1):
                    inside = half <= y < height - half and half <= x < width - half and x - d - half >= 0
                    if not inside:
                        got = _zncc_partial(left, right, y, x, d, half, 1e-8, partial)
                        want = _zncc_overlap(left, right, y, x, d, half, 1e-8)[0]
                        worst = max(worst, abs(got - want))
        assert worst < 1e-9, worst

    @pytest.mark.parametrize("dtype", [torch.float16, torch.float32, torch.float64])
    @pytest.mark.parametrize("size", [(8, 12), (9, 13), (2, 3)])
    def test_pyramid_levels_equal_avg_pool(self, dtype, size):
        """Each level is the 2x2 average, as ``F.avg_pool2d(image, 2)`` makes it, to the bit."""
        import torch.nn.functional as F

        from kstereo.matching.hierarchical import _pyramid

        image = (torch.randn(2, 3, *size, generator=torch.Generator().manual_seed(0)) * 100).to(dtype)
        levels = _pyramid(image, 2)
        assert torch.equal(levels[1], F.avg_pool2d(image, 2))

    def test_agrees_with_full_search(self):
        left, right = two_plane_pair(seed=3)
        result = HierarchicalZNCCMatcher(40, window=5, levels=3, radius=2)(left, right)
        full = zncc_cost_volume(left, right, 40, 5).argmax(1, keepdim=True).float()
        # x < 40: no match inside the right image; 76..100: half-occluded strip of the construction
        visible = torch.cat([(result.disparity == full)[..., 40:76], (result.disparity == full)[..., 100:]], -1)
        assert visible.float().mean() > 0.97, float(visible.float().mean())  # measured: 0.982

    def test_support_and_truncation_at_range_edges(self):
        left, right = shifted_pair(disparity=0)
        result = HierarchicalZNCCMatcher(16, window=5, levels=2, radius=2)(left, right)
        # d_raw = 0: offsets -2 and -1 fall below 0
        inner = result.disparity[..., 10:-10, 10:-10] == 0
        assert inner.float().mean() > 0.99
        sup = result.support[..., 10:-10, 10:-10]
        assert (sup[:, :2][inner.expand(-1, 2, -1, -1)] == 0).all()
        assert (result.cost_volume[result.support == 0] == 0).all()

    def test_odd_sizes_and_batch(self):
        left, right = torch.rand(2, 3, 37, 53), torch.rand(2, 3, 37, 53)
        result = HierarchicalZNCCMatcher(20, window=3, levels=3, radius=1)(left, right)
        assert result.disparity.shape == (2, 1, 37, 53)
        assert result.disparity.min() >= 0 and result.disparity.max() <= 20
        assert torch.equal(result.disparity, result.disparity.round())

    def test_torch_path_is_differentiable(self):
        left, right = shifted_pair(height=24, width=48, disparity=5)
        left.requires_grad_(True)
        result = HierarchicalZNCCMatcher(12, window=3, levels=2, radius=1)(left, right)
        result.cost_volume.sum().backward()
        assert torch.isfinite(left.grad).all() and left.grad.abs().sum() > 0

    def test_bad_settings(self):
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

    def test_exception(self):
        with pytest.raises(ValueError, match="max_disparity must be >= 1, got 0"):
            HierarchicalZNCCMatcher(0)
        with pytest.raises(TypeError, match="max_disparity must be an integer, got 8.0"):
            HierarchicalZNCCMatcher(8.0)
        with pytest.raises(ValueError, match="levels must be >= 1, got 0"):
            HierarchicalZNCCMatcher(8, levels=0)
        with pytest.raises(ValueError, match="radius must be >= 1, got 0"):
            HierarchicalZNCCMatcher(8, radius=0)
        with pytest.raises(ValueError, match="eps must be > 0.0, got 0.0"):
            HierarchicalZNCCMatcher(8, eps=0.0)
        with pytest.raises(ValueError, match="backend must be 'auto', 'numba' or 'torch', got 'cuda'"):
            HierarchicalZNCCMatcher(8, backend="cuda")
        matcher = HierarchicalZNCCMatcher(8, window=3, levels=2, radius=1)
        image = torch.rand(1, 1, 16, 24)
        with pytest.raises(TypeError, match="left must be a floating-point tensor"):
            matcher((image * 255).to(torch.uint8), (image * 255).to(torch.uint8))
        with pytest.raises(ValueError, match=r"left must have shape \(B, C, H, W\), got \(1, 16, 24\)"):
            matcher(image[0], image[0])
        with pytest.raises(ValueError, match="left and right must hold finite values"):
            matcher(image, torch.full_like(image, float("nan")))
        with pytest.raises(ValueError, match=r"levels=2 halves the \(1, 24\) image below one pixel"):
            matcher(torch.rand(1, 1, 1, 24), torch.rand(1, 1, 1, 24))

    @pytest.mark.slow
    def test_dynamo_torch_backend(self, device, torch_optimizer):
        # not fullgraph: the band search reads the disparities it gathers
        matcher = HierarchicalZNCCMatcher(8, window=3, levels=2, radius=1, backend="torch")
        left, right = (t.to(device) for t in shifted_pair(height=16, width=24, disparity=3))
        got, want = torch_optimizer(matcher)(left, right), matcher(left, right)
        assert isinstance(got, MatchResult)
        for a, b in zip(got, want, strict=True):
            torch.testing.assert_close(a, b)

    @pytest.mark.slow
    def test_dynamo_default_backend_on_cpu(self):
        """In a fresh process: once the kernels are compiled by an eager call, the same compile passes."""
        script = textwrap.dedent(
            """
            import torch
            from kstereo.matching import HierarchicalZNCCMatcher
            left = torch.rand(1, 1, 16, 24)
            right = torch.roll(left, -3, dims=-1)
            matcher = HierarchicalZNCCMatcher(8, window=3, levels=2, radius=1)
            got = torch.compile(matcher, backend="eager")(left, right)
            assert all(torch.equal(a, b) for a, b in zip(got, matcher(left, right), strict=True))
            """
        )
        run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr[-2000:]
