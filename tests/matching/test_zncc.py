import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from kstereo.matching import ZNCCCostVolume, zncc_cost_volume


def brute_force(left, right, max_disparity, window, eps=1e-8):
    """Loop over pixels and disparities with windows clipped to both images."""
    b, c, h, w = left.shape
    half = window // 2
    out = np.zeros((b, max_disparity + 1, h, w))
    L, R = left.double().numpy(), right.double().numpy()
    for bi in range(b):
        for d in range(max_disparity + 1):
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
                    out[bi, d, y, x] = ((a - a.mean()) * (t - t.mean())).mean() / np.sqrt(va * vt)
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
            ({"max_disparity": 40}, "smaller than the image width"),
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

    def test_exception(self):
        image = torch.rand(1, 1, 8, 10)
        with pytest.raises(TypeError, match="left must be a torch.Tensor, got list"):
            zncc_cost_volume([[0.0]], image, 2)
        with pytest.raises(ValueError, match=r"left and right must not be empty, got shape \(1, 1, 0, 10\)"):
            zncc_cost_volume(torch.rand(1, 1, 0, 10), torch.rand(1, 1, 0, 10), 2)
        with pytest.raises(ValueError, match="left and right must hold finite values"):
            zncc_cost_volume(image, torch.full_like(image, float("inf")), 2)
        with pytest.raises(TypeError, match="max_disparity must be an integer, got 2.0"):
            zncc_cost_volume(image, image, 2.0)
        with pytest.raises(ValueError, match="window must be odd, got 4"):
            ZNCCCostVolume(2, window=4)
        with pytest.raises(ValueError, match="max_disparity must be >= 0, got -1"):
            ZNCCCostVolume(-1)
        with pytest.raises(ValueError, match="smaller than the image width 10, got 10"):
            ZNCCCostVolume(10)(image, image)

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

    def test_dynamo(self, device, dtype, torch_optimizer):
        # not fullgraph: the finiteness checks and the shift of each disparity chunk read tensor values
        layer = ZNCCCostVolume(3, 3)
        compiled = torch_optimizer(layer)
        left = torch.rand(1, 1, 6, 8, device=device, dtype=dtype)
        right = torch.rand(1, 1, 6, 8, device=device, dtype=dtype)
        out = compiled(left, right)
        assert out.shape == (1, 4, 6, 8)
        torch.testing.assert_close(out, layer(left, right))
