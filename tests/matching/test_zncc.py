import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from kstereo.matching import ZNCCCostVolume, zncc_cost_volume
from kstereo.matching.zncc import center_images, zncc_volume_unchecked


def brute_force(left, right, max_disparity, window, eps=1e-8, min_disparity=0):
    """Loop over pixels and disparities with windows clipped to both images."""
    b, c, h, w = left.shape
    half = window // 2
    out = np.zeros((b, max_disparity - min_disparity + 1, h, w))
    L, R = left.double().numpy(), right.double().numpy()
    for bi in range(b):
        for i, d in enumerate(range(min_disparity, max_disparity + 1)):
            for y in range(h):
                for x in range(w):
                    a, t = [], []
                    for yy in range(max(0, y - half), min(h, y + half + 1)):
                        for xx in range(max(0, x - half), min(w, x + half + 1)):
                            if 0 <= xx - d < w:
                                a.append(L[bi, :, yy, xx])
                                t.append(R[bi, :, yy, xx - d])
                    if not a:
                        continue
                    a, t = np.concatenate(a), np.concatenate(t)
                    va, vt = a.var(), t.var()
                    if va * vt <= eps:
                        continue
                    out[bi, i, y, x] = ((a - a.mean()) * (t - t.mean())).mean() / np.sqrt(va * vt)
    return out


class TestZNCCCostVolume:
    def test_smoke(self, device, dtype):
        left = torch.rand(1, 2, 6, 9, device=device, dtype=dtype)
        volume, valid = zncc_cost_volume(left, torch.rand_like(left), 3, 3, return_valid=True)
        assert volume.device.type == device.type and volume.dtype == dtype and valid.dtype == torch.bool
        assert "max_disparity=3, window=3" in repr(ZNCCCostVolume(3, 3))

    @pytest.mark.parametrize("batch", [1, 3])
    @pytest.mark.parametrize(("channels", "height", "width"), [(1, 1, 6), (3, 9, 13), (8, 2, 30)])
    @pytest.mark.parametrize(("max_disparity", "window"), [(0, 1), (1, 3), (5, 5)])
    def test_cardinality(self, batch, channels, height, width, max_disparity, window, device, dtype):
        left = torch.rand(batch, channels, height, width, device=device, dtype=dtype)
        volume, valid = zncc_cost_volume(left, torch.rand_like(left), max_disparity, window, return_valid=True)
        assert volume.shape == valid.shape == (batch, max_disparity + 1, height, width)
        assert torch.isfinite(volume).all() and volume.abs().max() <= 1

    def test_matches_brute_force(self):
        left, right = torch.rand(2, 2, 9, 13), torch.rand(2, 2, 9, 13)
        volume = zncc_cost_volume(left, right, max_disparity=5, window=3)
        assert volume.shape == (2, 6, 9, 13)
        np.testing.assert_allclose(volume.numpy(), brute_force(left, right, 5, 3), atol=2e-5)

    def test_recovers_shift_and_range(self, dtype):
        left = torch.rand(1, 1, 20, 40, dtype=dtype)
        right = torch.roll(left, -5, dims=-1)
        volume, valid = zncc_cost_volume(left, right, 10, 5, return_valid=True)
        assert volume.dtype == dtype
        assert volume.min() >= -1 and volume.max() <= 1
        inner = volume[..., 3:-3, 15:-8]
        assert (inner.argmax(1) == 5).all()
        assert not valid[0, 10, :, :8].any()  # right window leaves the image
        assert valid[0, 0, 5, 5]

    def test_valid_marks_whole_windows_inside_both_images(self, device):
        left = torch.rand(1, 1, 7, 12, device=device)
        _, valid = zncc_cost_volume(left, torch.rand_like(left), 4, 3, return_valid=True)
        for d in range(5):
            # the right window at x - d is whole from x = d + 1, the left one up to x = W - 2
            want = torch.zeros(7, 12, dtype=torch.bool, device=device)
            want[1:-1, d + 1 : -1] = True
            assert torch.equal(valid[0, d], want), d

    def test_constant_images_are_finite_and_flagged(self):
        left = torch.full((1, 1, 8, 12), 0.5)
        volume, valid = zncc_cost_volume(left, left.clone(), 4, 3, return_valid=True)
        assert torch.isfinite(volume).all() and (volume == 0).all() and not valid.any()

    @settings(max_examples=20, deadline=None)
    @given(
        gain_l=st.floats(0.2, 5.0), bias_l=st.floats(-2.0, 2.0), gain_r=st.floats(0.2, 5.0), bias_r=st.floats(-2.0, 2.0)
    )
    def test_gain_bias_invariance(self, gain_l, bias_l, gain_r, bias_r):
        g = torch.Generator().manual_seed(1)
        left, right = torch.rand(1, 3, 10, 16, generator=g), torch.rand(1, 3, 10, 16, generator=g)
        ref = zncc_cost_volume(left, right, 6, 3)
        out = zncc_cost_volume(gain_l * left + bias_l, gain_r * right + bias_r, 6, 3)
        torch.testing.assert_close(out, ref, atol=2e-4, rtol=0)

    @pytest.mark.parametrize("chunk", [1, 5, 100])
    def test_chunk_does_not_change_the_volume(self, chunk, device):
        left, right = torch.rand(2, 3, 9, 20, device=device), torch.rand(2, 3, 9, 20, device=device)
        want, want_valid = zncc_cost_volume(left, right, 12, 5, return_valid=True)
        got, got_valid = zncc_cost_volume(left, right, 12, 5, return_valid=True, chunk=chunk)
        torch.testing.assert_close(got, want, atol=0, rtol=0)
        assert torch.equal(got_valid, want_valid)

    def test_gradcheck(self, device):
        left = torch.rand(1, 2, 5, 7, device=device, dtype=torch.float64, requires_grad=True)
        right = torch.rand(1, 2, 5, 7, device=device, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda a, b: zncc_cost_volume(a, b, 3, 3), (left, right))

    def test_module_equals_function(self, device, dtype):
        left = torch.rand(1, 4, 8, 10, device=device, dtype=dtype)
        right = torch.rand(1, 4, 8, 10, device=device, dtype=dtype)
        torch.testing.assert_close(ZNCCCostVolume(4, 3)(left, right), zncc_cost_volume(left, right, 4, 3))
        torch.testing.assert_close(
            ZNCCCostVolume(4, 5, eps=1e-3)(left, right), zncc_cost_volume(left, right, 4, 5, eps=1e-3)
        )

    def test_learned_features_gradient_flows(self):
        conv = torch.nn.Conv2d(1, 8, 3, padding=1)
        left, right = torch.rand(1, 1, 12, 20), torch.rand(1, 1, 12, 20)
        zncc_cost_volume(conv(left), conv(right), 6, 3).sum().backward()
        assert torch.isfinite(conv.weight.grad).all() and conv.weight.grad.abs().sum() > 0

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"max_disparity": 4, "min_disparity": 5}, "max_disparity must be >= 5, got 4"),
            ({"max_disparity": 4, "groups": 0}, "groups must be >= 1, got 0"),
            ({"max_disparity": 4, "groups": 3}, "groups=3 must divide the 1 channels"),
            ({"max_disparity": 4, "reference": "centre"}, 'reference must be "left" or "right", got \'centre\''),
            ({"max_disparity": 4, "window": 4}, "window must be odd"),
            ({"max_disparity": -1}, "max_disparity must be >= 0"),
            ({"max_disparity": 4, "window": 0}, "window must be >= 1, got 0"),
            ({"max_disparity": 4, "eps": 0.0}, "eps must be > 0.0, got 0.0"),
        ],
    )
    def test_bad_settings(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            zncc_cost_volume(torch.rand(1, 1, 8, 40), torch.rand(1, 1, 8, 40), **kwargs)

    def test_bad_inputs(self):
        with pytest.raises(ValueError, match="same shape"):
            zncc_cost_volume(torch.rand(1, 1, 8, 10), torch.rand(1, 3, 8, 10), 2)
        with pytest.raises(ValueError, match=r"\(B, C, H, W\)"):
            zncc_cost_volume(torch.rand(8, 10), torch.rand(8, 10), 2)
        with pytest.raises(TypeError, match="floating-point"):
            zncc_cost_volume(
                torch.zeros(1, 1, 8, 10, dtype=torch.uint8), torch.zeros(1, 1, 8, 10, dtype=torch.uint8), 2
            )
        bad = torch.rand(1, 1, 8, 10)
        bad[0, 0, 2, 2] = float("nan")
        with pytest.raises(ValueError, match="finite"):
            zncc_cost_volume(bad, bad, 2)

    @pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
    @pytest.mark.parametrize("side", ["left", "right"])
    @pytest.mark.parametrize("dtype", [torch.float16, torch.float32, torch.float64])
    def test_one_bad_pixel_is_refused(self, value, side, dtype):
        """The check reads each image's extremes: one NaN or inf pixel anywhere is enough."""
        image = torch.rand(2, 3, 8, 10, dtype=dtype)
        bad = image.clone()
        bad[1, 2, 5, 7] = value
        pair = (bad, image) if side == "left" else (image, bad)
        with pytest.raises(ValueError, match="left and right must hold finite values"):
            zncc_cost_volume(*pair, 2)

    def test_exception(self):
        image = torch.rand(1, 1, 8, 10)
        with pytest.raises(TypeError, match="left must be a torch.Tensor, got list"):
            zncc_cost_volume([[0.0]], image, 2)
        with pytest.raises(ValueError, match=r"left and right must not be empty, got shape \(1, 1, 0, 10\)"):
            zncc_cost_volume(torch.rand(1, 1, 0, 10), torch.rand(1, 1, 0, 10), 2)
        with pytest.raises(ValueError, match=r"left and right must not be empty, got shape \(0, 1, 8, 10\)"):
            zncc_cost_volume(torch.rand(0, 1, 8, 10), torch.rand(0, 1, 8, 10), 2)
        with pytest.raises(ValueError, match="left and right must be on the same device, got cpu and meta"):
            zncc_cost_volume(image, image.to("meta"), 2)
        with pytest.raises(ValueError, match="left and right must hold finite values"):
            zncc_cost_volume(image, torch.full_like(image, float("inf")), 2)
        with pytest.raises(TypeError, match="max_disparity must be an integer, got 2.0"):
            zncc_cost_volume(image, image, 2.0)
        with pytest.raises(ValueError, match="window must be odd, got 4"):
            ZNCCCostVolume(2, window=4)
        with pytest.raises(ValueError, match="max_disparity must be >= 0, got -1"):
            ZNCCCostVolume(-1)
        with pytest.raises(TypeError, match="min_disparity must be an integer, got 1.5"):
            ZNCCCostVolume(4, min_disparity=1.5)
        with pytest.raises(TypeError, match="groups must be an integer, got 2.0"):
            ZNCCCostVolume(4, groups=2.0)
        with pytest.raises(ValueError, match="reference must be"):
            ZNCCCostVolume(4, reference="Right")
        with pytest.raises(ValueError, match="groups=3 must divide the 4 channels of left and right"):
            ZNCCCostVolume(4, 3, groups=3)(torch.rand(1, 4, 6, 8), torch.rand(1, 4, 6, 8))

    @pytest.mark.parametrize("chunk", [0, -1])
    def test_bad_chunk_is_named(self, chunk):
        image = torch.rand(1, 1, 4, 6)
        with pytest.raises(ValueError) as info:
            zncc_cost_volume(image, image, 2, 3, chunk=chunk)
        assert "chunk" in str(info.value)

    def test_module_checks_eps_when_built(self):
        with pytest.raises(ValueError, match="eps must be > 0.0, got 0.0"):
            ZNCCCostVolume(2, 3, eps=0.0)
        with pytest.raises(ValueError, match="eps must be a finite number, got nan"):
            ZNCCCostVolume(2, 3, eps=float("nan"))

    @pytest.mark.parametrize("kwargs", [{}, {"groups": 2, "min_disparity": -2, "reference": "right"}])
    def test_dynamo_fullgraph(self, kwargs, device, dtype, torch_optimizer):
        # no graph break: the finiteness check is skipped while compiling, disparities are Python ints
        layer = ZNCCCostVolume(12, 3, **kwargs)
        compiled = torch_optimizer(layer, fullgraph=True)
        left = torch.rand(1, 4, 6, 8, device=device, dtype=dtype)
        right = torch.rand(1, 4, 6, 8, device=device, dtype=dtype)
        with torch.no_grad():
            torch.testing.assert_close(compiled(left, right), layer(left, right))
        left.requires_grad_(True)
        compiled(left, right).square().sum().backward()
        want = torch.autograd.grad(layer(left, right).square().sum(), left)[0]
        torch.testing.assert_close(left.grad, want)


class TestUnchangedDefaults:
    """The default path gives the engine that the matcher and the confidence cues use, bit for bit."""

    @pytest.mark.parametrize(
        ("shape", "max_disparity", "window"),
        [((2, 3, 9, 20), 12, 5), ((1, 1, 6, 8), 7, 3), ((3, 8, 2, 30), 5, 5), ((1, 4, 7, 10), 25, 3)],
    )
    @pytest.mark.parametrize("chunk", [1, 5, 16])
    def test_bit_identical_to_the_matcher_engine(self, shape, max_disparity, window, chunk, dtype):
        left, right = torch.rand(shape, dtype=dtype), torch.rand(shape, dtype=dtype)
        centred = center_images(left), center_images(right)
        want, want_valid = zncc_volume_unchecked(*centred, max_disparity, window, 1e-8, chunk)
        got, got_valid = zncc_cost_volume(left, right, max_disparity, window, return_valid=True, chunk=chunk)
        assert torch.equal(got, want) and torch.equal(got_valid, want_valid)


class TestDisparityRange:
    def test_min_disparity_is_a_slice_of_the_full_volume(self, device):
        left, right = torch.rand(2, 3, 7, 15, device=device), torch.rand(2, 3, 7, 15, device=device)
        full, full_valid = zncc_cost_volume(left, right, 10, 3, return_valid=True)
        part, part_valid = zncc_cost_volume(left, right, 10, 3, return_valid=True, min_disparity=4)
        assert part.shape == (2, 7, 7, 15)
        torch.testing.assert_close(part, full[:, 4:], atol=0, rtol=0)
        assert torch.equal(part_valid, full_valid[:, 4:])

    def test_negative_disparities_match_brute_force(self):
        left, right = torch.rand(1, 2, 6, 11), torch.rand(1, 2, 6, 11)
        volume = zncc_cost_volume(left, right, 2, 3, min_disparity=-4)
        assert volume.shape == (1, 7, 6, 11)
        np.testing.assert_allclose(volume.numpy(), brute_force(left, right, 2, 3, min_disparity=-4), atol=2e-5)

    @pytest.mark.parametrize("max_disparity", [12, 13, 30])
    def test_range_at_and_beyond_the_width(self, max_disparity):
        left, right = torch.rand(1, 2, 5, 12), torch.rand(1, 2, 5, 12)
        volume, valid = zncc_cost_volume(left, right, max_disparity, 3, return_valid=True, chunk=4)
        assert volume.shape == (1, max_disparity + 1, 5, 12)
        np.testing.assert_allclose(volume.numpy(), brute_force(left, right, max_disparity, 3), atol=2e-5)
        # from d = W + 1 on every window lies wholly outside the right image: 0 and invalid
        assert (volume[:, 13:] == 0).all() and not valid[:, 12:].any()
        torch.testing.assert_close(volume[:, :12], zncc_cost_volume(left, right, 11, 3), atol=0, rtol=0)

    def test_right_reference_finds_the_shift_on_the_right_grid(self):
        left = torch.rand(1, 1, 20, 40)
        right = torch.roll(left, -5, dims=-1)  # right(x) = left(x + 5)
        volume, valid = zncc_cost_volume(left, right, 10, 5, return_valid=True, reference="right")
        assert (volume[..., 3:-3, 3:-10].argmax(1) == 5).all()
        assert not valid[0, 10, :, -8:].any()  # the left window at x + d leaves the image
        assert valid[0, 0, 5, 5]

    def test_right_reference_is_the_mirrored_left_reference(self):
        left, right = torch.rand(2, 4, 7, 13), torch.rand(2, 4, 7, 13)
        got = zncc_cost_volume(left, right, 6, 3, min_disparity=-1, groups=2, reference="right")
        want = zncc_cost_volume(right.flip(-1), left.flip(-1), 6, 3, min_disparity=-1, groups=2).flip(-1)
        torch.testing.assert_close(got, want, atol=0, rtol=0)


class TestGroups:
    @pytest.mark.parametrize("groups", [1, 2, 4])
    def test_each_group_is_its_own_window_vector(self, groups, device, dtype):
        left = torch.rand(2, 8, 6, 10, device=device, dtype=dtype)
        right = torch.rand(2, 8, 6, 10, device=device, dtype=dtype)
        volume, valid = zncc_cost_volume(left, right, 5, 3, return_valid=True, groups=groups)
        assert volume.shape == valid.shape == (2, groups, 6, 6, 10)
        per = 8 // groups
        for g in range(groups):
            want, want_valid = zncc_cost_volume(
                left[:, g * per : (g + 1) * per], right[:, g * per : (g + 1) * per], 5, 3, return_valid=True
            )
            torch.testing.assert_close(volume[:, g], want)
            assert torch.equal(valid[:, g], want_valid)

    def test_groups_differ_from_one_vector(self):
        left, right = torch.rand(1, 4, 6, 10), torch.rand(1, 4, 6, 10)
        single = zncc_cost_volume(left, right, 3, 3)
        grouped = zncc_cost_volume(left, right, 3, 3, groups=2)
        assert not torch.allclose(grouped.mean(1), single, atol=1e-3)

    def test_module_equals_function(self):
        left, right = torch.rand(1, 6, 5, 9), torch.rand(1, 6, 5, 9)
        layer = ZNCCCostVolume(11, 3, min_disparity=-1, groups=3, reference="right", chunk=4)
        want = zncc_cost_volume(left, right, 11, 3, chunk=4, min_disparity=-1, groups=3, reference="right")
        torch.testing.assert_close(layer(left, right), want, atol=0, rtol=0)
        assert repr(layer).endswith("(max_disparity=11, window=3, min_disparity=-1, groups=3, reference='right')")

    @pytest.mark.parametrize(
        "kwargs",
        [{"groups": 2}, {"min_disparity": -3, "chunk": 3}, {"reference": "right"}, {"groups": 2, "min_disparity": 5}],
    )
    def test_gradcheck(self, kwargs):
        left = torch.rand(1, 2, 5, 7, dtype=torch.float64, requires_grad=True)
        right = torch.rand(1, 2, 5, 7, dtype=torch.float64, requires_grad=True)
        # max_disparity 9 > width: the last chunks never read the right image
        assert torch.autograd.gradcheck(
            lambda a, b: zncc_cost_volume(a, b, 9, 3, **kwargs), (left, right), fast_mode=True
        )


def offset_features(channels, height, width, disparity, offset, seed=0):
    """Smooth unit-variance features with a per-channel offset in [-offset, offset]; the right
    view is the left one shifted by ``disparity``."""
    g = torch.Generator().manual_seed(seed)
    base = torch.nn.functional.avg_pool2d(torch.randn(1, channels, height, width + disparity, generator=g), 3, 1, 1)
    base = base / base.std()
    shift = (torch.rand(1, channels, 1, 1, generator=g) * 2 - 1) * offset
    return base[..., :width] + shift, base[..., disparity : width + disparity] + shift


class TestHalfPrecision:
    @pytest.mark.parametrize("low", [torch.float16, torch.bfloat16])
    @pytest.mark.parametrize("groups", [None, 4])
    def test_argmax_agrees_with_float32(self, low, groups):
        left, right = offset_features(16, 40, 64, 5, offset=8.0)
        want = zncc_cost_volume(left, right, 16, 5, groups=groups).argmax(-3)
        volume = zncc_cost_volume(left.to(low), right.to(low), 16, 5, groups=groups)
        assert volume.dtype == low
        # measured 0.9996 / 1.0 (float16) and 0.9973 / 0.9986 (bfloat16), ungrouped / 4 groups
        assert (volume.argmax(-3) == want).float().mean() >= 0.99

    def test_upcast_is_what_keeps_bfloat16_right(self):
        from kstereo.matching._zncc_grouped import grouped_volume
        from kstereo.matching.zncc import _group_center

        left, right = offset_features(16, 40, 64, 5, offset=16.0)
        want = zncc_cost_volume(left, right, 16, 5).argmax(1)
        low = left.bfloat16(), right.bfloat16()
        got = zncc_cost_volume(*low, 16, 5).argmax(1)
        # the same sums taken in bfloat16 instead: measured 0.59 against 0.993 with the upcast
        naive = grouped_volume(*(_group_center(t, None) for t in low), range(17), 5, 1e-8, 16)[0][:, 0].argmax(1)
        assert (got == want).float().mean() >= 0.99 > 0.9 > (naive == want).float().mean()

    def test_half_gradients_reach_the_features(self):
        conv = torch.nn.Conv2d(1, 8, 3, padding=1).half()
        left, right = torch.rand(1, 1, 10, 16).half(), torch.rand(1, 1, 10, 16).half()
        zncc_cost_volume(conv(left), conv(right), 6, 3, groups=2).float().sum().backward()
        assert conv.weight.grad.dtype == torch.float16 and torch.isfinite(conv.weight.grad).all()
        assert conv.weight.grad.abs().sum() > 0


def saved_bytes(fn):
    """Bytes autograd packs while ``fn`` runs (each storage once), and ``fn``'s result."""
    storages = {}

    def pack(t):
        storages[t.untyped_storage().data_ptr()] = t.untyped_storage().nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        out = fn()
    return sum(storages.values()), out


class TestMemory:
    @pytest.mark.slow  # large volumes
    def test_saved_tensors_stay_within_four_volumes(self):
        # the case: C = 32 features at 68x120, D = 48
        left = torch.rand(1, 32, 68, 120, requires_grad=True)
        right = torch.rand(1, 32, 68, 120, requires_grad=True)
        saved, volume = saved_bytes(lambda: zncc_cost_volume(left, right, 47, 7))
        assert saved <= 4 * volume.nbytes  # measured 1.33x: the two centred inputs
        old, _ = saved_bytes(lambda: zncc_volume_unchecked(center_images(left), center_images(right), 47, 7, 1e-8)[0])
        assert old > 40 * volume.nbytes  # measured 54.6x for the engine without recomputation
        volume.sum().backward()
        assert torch.isfinite(left.grad).all() and left.grad.abs().sum() > 0

    def test_recomputed_gradient_equals_plain_autograd(self):
        from kstereo.matching._zncc_grouped import _volume
        from kstereo.matching.zncc import _window_stacks

        left = torch.rand(2, 6, 7, 12, dtype=torch.float64, requires_grad=True)
        right = torch.rand(2, 6, 7, 12, dtype=torch.float64, requires_grad=True)
        weight = torch.randn(2, 3, 15, 7, 12, dtype=torch.float64)
        got = torch.autograd.grad(
            (zncc_cost_volume(left, right, 14, 3, chunk=5, groups=3) * weight).sum(), (left, right)
        )
        plain = _volume(*_window_stacks(left, right, 3, "left"), range(15), 3, 1e-8, 5)[0]
        want = torch.autograd.grad((plain * weight).sum(), (left, right))
        for g, w in zip(got, want, strict=True):
            torch.testing.assert_close(g, w)
