import math

import pytest
import torch
from torch import nn

from kstereo.losses import (
    LeftRightConsistencyLoss,
    OutlierSelfLabelLoss,
    PhotometricZNCCLoss,
    PosteriorPull,
    l2_sp,
    left_right_consistency_loss,
    left_right_difference,
    occlusion_mask,
    outlier_self_labels,
    photometric_zncc_cost,
    photometric_zncc_loss,
    sample_rows,
    self_label_bce,
)


def smooth_pair(shift: float, height: int = 24, width: int = 80, channels: int = 1, dtype=torch.float64, top=1.2):
    """A band-limited texture (12 waves up to ``top`` + 0.1 rad/px) and the same texture ``shift``
    px to the left (left x matches right x - shift)."""
    g = torch.Generator().manual_seed(3)
    freqs = torch.rand(12, generator=g, dtype=torch.float64) * top + 0.1
    phases = torch.rand(12, 3, generator=g, dtype=torch.float64) * 6.28
    rows = torch.rand(12, generator=g, dtype=torch.float64) * 0.6
    y = torch.arange(height, dtype=torch.float64).view(-1, 1)
    x = torch.arange(width, dtype=torch.float64).view(1, -1)

    def texture(xs):
        out = []
        for c in range(channels):
            t = sum(torch.sin(freqs[i] * xs + rows[i] * y + phases[i, c]) for i in range(12))
            out.append(0.5 + t / 24)
        return torch.stack(out)[None].to(dtype)

    return texture(x), texture(x + shift)


class TestSampleRows:
    @pytest.mark.parametrize("interpolation", ["lanczos", "cubic", "linear"])
    def test_exact_at_integers(self, interpolation, dtype):
        image = torch.rand(2, 3, 4, 9, dtype=dtype)
        columns = torch.arange(9, dtype=dtype).view(1, 1, 1, 9).expand(2, 1, 4, 9).contiguous()
        torch.testing.assert_close(sample_rows(image, columns, interpolation), image)

    def test_cubic_reproduces_quadratics(self, dtype):
        x = torch.arange(12, dtype=dtype)
        row = (0.3 * x**2 - x + 2).view(1, 1, 1, -1)
        where = torch.tensor([2.25, 5.5, 7.9], dtype=dtype).view(1, 1, 1, 3)
        torch.testing.assert_close(sample_rows(row, where, "cubic"), 0.3 * where**2 - where + 2)
        torch.testing.assert_close(
            sample_rows(row, where, "linear")[0, 0, 0, 1], 0.5 * (row[0, 0, 0, 5] + row[0, 0, 0, 6])
        )

    def test_lanczos_reproduces_constants_and_is_smooth(self, dtype):
        row = torch.full((1, 1, 1, 12), 0.7, dtype=dtype)
        where = torch.tensor([2.25, 5.5, 7.9], dtype=dtype).view(1, 1, 1, 3)
        torch.testing.assert_close(sample_rows(row, where), torch.full_like(where, 0.7))
        x = torch.arange(12, dtype=torch.float64)
        wave = torch.sin(0.4 * x).view(1, 1, 1, -1)
        at = torch.tensor([3.3, 6.6], dtype=torch.float64).view(1, 1, 1, 2)
        torch.testing.assert_close(sample_rows(wave, at), torch.sin(0.4 * at), atol=5e-3, rtol=0)

    def test_refuses_bad_inputs(self):
        image = torch.rand(1, 1, 4, 6)
        with pytest.raises(ValueError, match="columns must have shape"):
            sample_rows(image, torch.zeros(1, 2, 4, 6))
        with pytest.raises(TypeError, match="float"):
            sample_rows(image.to(torch.int32), torch.zeros(1, 1, 4, 6))
        with pytest.raises(TypeError, match="one float type"):
            sample_rows(image, torch.zeros(1, 1, 4, 6, dtype=torch.float64))
        with pytest.raises(ValueError, match="interpolation"):
            sample_rows(image, torch.zeros(1, 1, 4, 6), "nearest")
        with pytest.raises(ValueError, match="share B and H"):
            sample_rows(image, torch.zeros(1, 1, 3, 6))


class TestOcclusionMask:
    def test_hidden_band_behind_a_near_surface(self):
        d = torch.full((1, 1, 2, 20), 2.0)
        d[..., 10:] = 6.0  # near surface: the 4 left pixels before it are hidden in the right view
        visible = occlusion_mask(d)
        assert not visible[..., 6:10].any() and visible[..., :6].all() and visible[..., 10:].all()

    def test_refuses_bad_shape(self):
        with pytest.raises(ValueError, match="disparity must have shape"):
            occlusion_mask(torch.zeros(1, 2, 3, 4))


class TestPhotometric:
    def test_zero_at_the_true_disparity(self, dtype):
        left, right = smooth_pair(0.0, dtype=dtype)
        right = torch.roll(left, -4, dims=-1)
        cost, valid = photometric_zncc_cost(left, right, torch.full((1, 1, 24, 80), 4.0, dtype=dtype))
        assert valid.float().mean() > 0.6  # all but the windows' margin
        assert float(cost[valid].max()) < 1e-4

    @pytest.mark.parametrize("symmetric", [True, False])
    def test_minimum_at_the_sub_pixel_shift(self, symmetric):
        left, right = smooth_pair(3.3)
        scan = torch.linspace(3.0, 3.6, 61, dtype=torch.float64)
        losses = [float(photometric_zncc_loss(left, right, torch.full((1, 1, 24, 80), float(d), dtype=torch.float64),
                                              symmetric=symmetric)) for d in scan]  # fmt: skip
        best = float(scan[int(torch.tensor(losses).argmin())])
        assert abs(best - 3.3) <= 0.02

    @pytest.mark.parametrize("shift", [3.25, 3.8])
    def test_lanczos_is_the_least_biased(self, shift):
        # high frequencies: interpolation's phase error moves the photometric optimum
        left, right = smooth_pair(shift, width=120, top=2.0)
        scan = torch.linspace(shift - 0.2, shift + 0.2, 81, dtype=torch.float64)

        def error(interpolation, symmetric=False):
            maps = [torch.full((1, 1, 24, 120), float(d), dtype=torch.float64) for d in scan]
            values = [float(photometric_zncc_loss(left, right, m, symmetric=symmetric, interpolation=interpolation))
                      for m in maps]  # fmt: skip
            return abs(float(scan[int(torch.tensor(values).argmin())]) - shift)

        assert error("lanczos") <= 0.01
        assert error("lanczos") < error("cubic") <= error("cubic", symmetric=True)

    def test_gain_and_offset_free(self):
        left, right = smooth_pair(2.5, channels=3)
        d = torch.full((1, 1, 24, 80), 2.3, dtype=torch.float64)
        a = photometric_zncc_loss(left, right, d)
        b = photometric_zncc_loss(left, 0.8 * right + 0.1, d)
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-9)

    def test_occluded_and_outside_pixels_do_not_count(self):
        left, right = smooth_pair(2.0)
        d = torch.full((1, 1, 24, 80), 2.0, dtype=torch.float64)
        d[..., 40:] = 8.0
        _, valid = photometric_zncc_cost(left, right, d, window=3)
        assert not valid[..., :2].any()  # matches left of the right frame
        assert not valid[..., 35:39].any()  # hidden behind the near surface
        _, unmasked = photometric_zncc_cost(left, right, d, window=3, occlusion=False)
        assert unmasked[..., 35:39].any()

    def test_mask_and_reductions(self):
        left, right = smooth_pair(2.0)
        d = torch.full((1, 1, 24, 80), 2.2, dtype=torch.float64)
        mask = torch.zeros(1, 1, 24, 80, dtype=torch.bool)
        mask[..., 8:16, 20:60] = True
        cost, valid = photometric_zncc_cost(left, right, d, mask=mask)
        assert not valid[~mask].any() and valid.any()
        none = photometric_zncc_loss(left, right, d, mask=mask, reduction="none")
        torch.testing.assert_close(none, cost * valid)
        total = photometric_zncc_loss(left, right, d, mask=mask, reduction="sum")
        mean = photometric_zncc_loss(left, right, d, mask=mask)
        torch.testing.assert_close(mean, total / valid.sum())
        empty = photometric_zncc_loss(left, right, d, mask=torch.zeros_like(mask))
        assert float(empty) == 0.0

    def test_gradcheck(self):
        left, right = smooth_pair(2.0, height=9, width=16)
        g = torch.Generator().manual_seed(1)
        d = (1.6 + 0.3 * torch.rand(1, 1, 9, 16, generator=g, dtype=torch.float64)).requires_grad_()
        left = left.clone().requires_grad_()
        for symmetric, interpolation in ((True, "cubic"), (False, "lanczos"), (False, "linear")):
            assert torch.autograd.gradcheck(
                lambda dd, ll, s=symmetric, i=interpolation: photometric_zncc_loss(
                    ll, right, dd, window=3, symmetric=s, interpolation=i
                ),
                (d, left),
            )

    def test_module_equals_function(self, dtype):
        left, right = smooth_pair(2.0, channels=3, dtype=dtype)
        d = torch.full((1, 1, 24, 80), 2.4, dtype=dtype)
        module = PhotometricZNCCLoss(window=5, symmetric=False, interpolation="linear", reduction="sum")
        expected = photometric_zncc_loss(left, right, d, 5, None, False, True, "linear", reduction="sum")
        torch.testing.assert_close(PhotometricZNCCLoss()(left, right, d), photometric_zncc_loss(left, right, d))
        torch.testing.assert_close(module(left, right, d), expected)

    def test_refuses_bad_inputs(self):
        left = torch.rand(1, 1, 8, 16)
        d = torch.zeros(1, 1, 8, 16)
        with pytest.raises(ValueError, match="same shape"):
            photometric_zncc_loss(left, torch.rand(1, 1, 8, 15), d)
        with pytest.raises(ValueError, match="must share B, H and W"):
            photometric_zncc_loss(left, left, torch.zeros(1, 1, 8, 15))
        with pytest.raises(TypeError, match="one float type"):
            photometric_zncc_loss(left, left, d.double())
        with pytest.raises(ValueError, match="odd"):
            photometric_zncc_loss(left, left, d, window=4)
        with pytest.raises(ValueError, match="reduction"):
            photometric_zncc_loss(left, left, d, reduction="max")
        with pytest.raises(ValueError, match="mask must have shape"):
            photometric_zncc_loss(left, left, d, mask=torch.ones(1, 1, 8, 4, dtype=torch.bool))
        with pytest.raises(ValueError, match="interpolation"):
            PhotometricZNCCLoss(interpolation="area")


class TestLeftRight:
    def test_consistent_maps_agree(self, dtype):
        d = torch.full((1, 1, 3, 12), 2.0, dtype=dtype)
        difference, inside = left_right_difference(d + 0.5, d)
        torch.testing.assert_close(difference[inside], torch.full_like(difference[inside], 0.5))
        assert not inside[..., :2].any()
        assert float(left_right_consistency_loss(d + 0.5, d)) == pytest.approx(0.5)
        assert float(left_right_consistency_loss(d + 3.0, d)) == 0.0  # beyond max_difference: not counted
        assert float(left_right_consistency_loss(d + 3.0, d, max_difference=None)) == pytest.approx(3.0)

    def test_gradcheck_and_module(self):
        g = torch.Generator().manual_seed(0)
        d_left = (2.2 + 0.5 * torch.rand(1, 1, 4, 12, generator=g, dtype=torch.float64)).requires_grad_()
        d_right = 2.0 + torch.rand(1, 1, 4, 12, generator=g, dtype=torch.float64)
        assert torch.autograd.gradcheck(lambda a: left_right_consistency_loss(a, d_right), (d_left,))
        torch.testing.assert_close(
            LeftRightConsistencyLoss(1.0, "sum")(d_left, d_right), left_right_consistency_loss(d_left, d_right, None,
                                                                                               1.0, "sum")
        )  # fmt: skip

    def test_refuses_bad_inputs(self):
        with pytest.raises(ValueError, match="same shape"):
            left_right_difference(torch.zeros(1, 1, 2, 3), torch.zeros(1, 1, 2, 4))
        with pytest.raises(TypeError, match="one float type"):
            left_right_difference(torch.zeros(1, 1, 2, 3), torch.zeros(1, 1, 2, 3, dtype=torch.float64))


class TestSelfLabels:
    def test_labels(self):
        diff = torch.tensor([[[[0.1, 5.0, 1.0, 0.2, 0.1, math.inf]]]])
        cost = torch.tensor([[[[0.02, 0.02, 0.02, 0.5, 0.02, 0.02]]]])
        margin = torch.tensor([[[[0.1, 0.1, 0.1, 0.1, -0.2, 0.1]]]])
        labels, known = outlier_self_labels(diff, cost, margin)
        assert labels.tolist() == [[[[0.0, 1.0, 0.0, 0.0, 1.0, 0.0]]]]
        assert known.tolist() == [[[[True, True, False, False, True, False]]]]

    def test_bce_gradcheck_and_module(self):
        p = torch.tensor([[[[0.2, 0.7, 0.4]]]], dtype=torch.float64, requires_grad=True)
        labels = torch.tensor([[[[0.0, 1.0, 1.0]]]], dtype=torch.float64)
        known = torch.tensor([[[[True, True, False]]]])
        assert torch.autograd.gradcheck(lambda q: self_label_bce(q, labels, known), (p,))
        expected = -(math.log(0.8) + math.log(0.7)) / 2
        assert float(self_label_bce(p, labels, known).detach()) == pytest.approx(expected)
        diff = torch.tensor([[[[0.1, 5.0, 1.0]]]], dtype=torch.float64)
        cost = torch.full((1, 1, 1, 3), 0.01, dtype=torch.float64)
        torch.testing.assert_close(OutlierSelfLabelLoss()(p, diff, cost), self_label_bce(p, labels, known))

    def test_refuses_bad_inputs(self):
        with pytest.raises(ValueError, match="shape"):
            outlier_self_labels(torch.zeros(1, 1, 2, 2), torch.zeros(1, 1, 2, 3))
        with pytest.raises(ValueError):
            outlier_self_labels(torch.zeros(1, 1, 2, 2), torch.zeros(1, 1, 2, 2), outlier_difference=0.1)
        with pytest.raises(ValueError, match="labels"):
            self_label_bce(torch.zeros(1, 1, 2, 2), torch.zeros(1, 1, 2, 3), torch.ones(1, 1, 2, 2, dtype=torch.bool))


class TestPull:
    def test_l2_sp_and_gradcheck(self):
        w = torch.tensor([1.0, 3.0], dtype=torch.float64, requires_grad=True)
        ref = {"w": torch.tensor([1.0, 1.0], dtype=torch.float64)}
        assert float(l2_sp({"w": w}, ref, 2.0)) == pytest.approx(0.5)
        assert torch.autograd.gradcheck(lambda x: l2_sp({"w": x}, ref, 0.5), (w,))
        with pytest.raises(ValueError, match="no weights"):
            l2_sp({"v": w}, ref)
        with pytest.raises(ValueError, match="shape"):
            l2_sp({"w": torch.zeros(3)}, ref)

    def test_module_pulls_only_its_weights(self):
        layer = nn.Sequential(nn.Linear(3, 2), nn.Linear(2, 1))
        layer[0].requires_grad_(False)
        pull = PosteriorPull(layer, scale=0.5)
        assert pull.names == ["1.weight", "1.bias"]
        assert float(pull(layer).detach()) == 0.0
        with torch.no_grad():
            layer[1].bias.add_(1.0)
            layer[0].bias.add_(5.0)  # not pulled
        loss = pull(layer)
        assert float(loss.detach()) == pytest.approx(2.0)
        expected = l2_sp({n: p for n, p in layer.named_parameters() if n.startswith("1.")}, pull.reference(), 0.5)
        torch.testing.assert_close(loss, expected)
        loss.backward()
        assert layer[0].bias.grad is None and layer[1].bias.grad is not None
        with pytest.raises(ValueError, match="no parameters"):
            PosteriorPull(layer, names=["2.weight"])
