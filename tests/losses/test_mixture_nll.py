import math

import pytest
import torch

from kstereo.losses import MixtureSigmaNLL, mixture_log_sigma, mixture_sigma, mixture_sigma_nll


def gaussian_nll(residual, sigma):
    return math.log(sigma) + 0.5 * (residual / sigma) ** 2 + 0.5 * math.log(2 * math.pi)


def maps(batch, height, width, device, dtype):
    def rand():
        return torch.rand(batch, 1, height, width, device=device, dtype=dtype)

    return rand() * 10, rand(), rand() * 10


class TestMixtureSigma:
    def test_interpolates(self, device, dtype):
        p_out = torch.tensor([0.0, 0.25, 1.0], device=device, dtype=dtype)
        torch.testing.assert_close(
            mixture_sigma(p_out, 0.5, 4.5), torch.tensor([0.5, 1.5, 4.5], device=device, dtype=dtype)
        )


class TestMixtureSigmaNLL:
    def test_smoke(self, device, dtype):
        loss = MixtureSigmaNLL(0.5, 3.0)(*maps(2, 3, 4, device, dtype))
        assert loss.shape == () and loss.dtype == dtype and loss.device.type == device.type
        assert torch.isfinite(loss)
        assert "sigma_in=0.5, sigma_out=3.0" in repr(MixtureSigmaNLL(0.5, 3.0))

    @pytest.mark.parametrize(("batch", "height", "width"), [(1, 1, 1), (2, 5, 7), (3, 16, 2)])
    def test_cardinality_is_a_pixel_mean(self, batch, height, width, device, dtype):
        prediction, p_out, target = maps(batch, height, width, device, dtype)
        loss = mixture_sigma_nll(prediction, p_out, target, 0.5, 3.0)
        assert loss.shape == ()
        sigma = (0.5 + 2.5 * p_out).double().flatten().tolist()
        residual = (target - prediction).double().flatten().tolist()
        want = sum(gaussian_nll(r, s) for r, s in zip(residual, sigma, strict=True)) / len(sigma)
        assert math.isclose(float(loss), want, rel_tol=1e-5)

    def test_value_and_mixture(self):
        pred = torch.zeros(1, 1, 2, 2)
        target = torch.full_like(pred, 2.0)
        p_out = torch.full_like(pred, 0.5)
        sigma = 0.5 + (4.5 - 0.5) * 0.5
        expected = math.log(sigma) + 0.5 * (2.0 / sigma) ** 2 + 0.5 * math.log(2 * math.pi)
        assert math.isclose(float(mixture_sigma_nll(pred, p_out, target, 0.5, 4.5)), expected, rel_tol=1e-6)
        loss = MixtureSigmaNLL(0.5, 4.5)
        assert math.isclose(float(loss(pred, p_out, target)), expected, rel_tol=1e-6)
        assert math.isclose(
            float(loss(pred, p_out, target, sigma_in=1.0, sigma_out=1.0)),
            0.5 * 4 + 0.5 * math.log(2 * math.pi),
            rel_tol=1e-6,
        )

    def test_masks_invalid_ground_truth(self):
        pred = torch.zeros(1, 1, 2, 2, requires_grad=True)
        target = torch.tensor([[[[1.0, float("inf")], [float("nan"), 1.0]]]])
        loss = mixture_sigma_nll(pred, torch.zeros_like(pred), target, 1.0, 5.0)
        loss.backward()
        assert torch.isfinite(loss) and torch.isfinite(pred.grad).all()
        assert pred.grad[0, 0, 0, 1] == 0 and pred.grad[0, 0, 1, 0] == 0
        empty = mixture_sigma_nll(pred, torch.zeros_like(pred), torch.full_like(target, float("inf")), 1.0, 5.0)
        assert float(empty.detach()) == 0.0
        pred.grad = None
        empty.backward()  # no valid pixel: a zero gradient too, not NaN
        assert torch.equal(pred.grad, torch.zeros_like(pred))

    def test_mask_selects_pixels(self, device, dtype):
        prediction, p_out, target = maps(2, 3, 4, device, dtype)
        mask = torch.rand(2, 1, 3, 4, device=device) > 0.5
        mask[0, 0, 0, 0] = True
        masked = mixture_sigma_nll(prediction, p_out, target, 0.5, 3.0, mask=mask)
        # the same as the loss of the kept pixels alone, whatever the others hold
        kept = [t[mask].view(1, 1, 1, -1) for t in (prediction, p_out, target)]
        torch.testing.assert_close(masked, mixture_sigma_nll(*kept, 0.5, 3.0))
        float_mask = mixture_sigma_nll(prediction, p_out, target, 0.5, 3.0, mask=mask.to(dtype))
        torch.testing.assert_close(float_mask, masked)

    def test_max_residual_clips_the_pull_on_the_regression(self, device):
        prediction = torch.zeros(1, 1, 1, 2, device=device, requires_grad=True)
        target = torch.tensor([[[[0.5, 30.0]]]], device=device)
        p_out = torch.zeros_like(target)
        loss = mixture_sigma_nll(prediction, p_out, target, 1.0, 5.0, max_residual=2.0)
        want = (gaussian_nll(0.5, 1.0) + gaussian_nll(2.0, 1.0)) / 2
        assert math.isclose(float(loss.detach()), want, rel_tol=1e-6)
        loss.backward()
        assert prediction.grad[0, 0, 0, 0] != 0 and prediction.grad[0, 0, 0, 1] == 0
        torch.testing.assert_close(
            MixtureSigmaNLL(1.0, 5.0, max_residual=2.0)(prediction, p_out, target), loss.detach(), rtol=0, atol=0
        )

    def test_outlier_prefers_high_p_out(self):
        pred, target = torch.zeros(1, 1, 1, 1), torch.full((1, 1, 1, 1), 10.0)
        p = torch.tensor([[[[0.5]]]], requires_grad=True)
        mixture_sigma_nll(pred, p, target, 0.3, 5.0).backward()
        assert p.grad < 0  # a large error pushes p_out up
        p.grad = None
        mixture_sigma_nll(pred, p, pred.clone(), 0.3, 5.0).backward()
        assert p.grad > 0  # a correct pixel pushes p_out down

    def test_exception(self):
        pred = torch.rand(1, 1, 3, 3)
        with pytest.raises(ValueError, match="sigma_in must be > 0"):
            mixture_sigma_nll(pred, pred, pred, 0.0, 3.0)
        with pytest.raises(ValueError, match="sigma_out must be > 0.0, got -1.0"):
            mixture_sigma_nll(pred, pred, pred, 0.5, -1.0)
        with pytest.raises(ValueError, match="same shape"):
            mixture_sigma_nll(pred, pred[..., :2], pred, 0.5, 3.0)
        with pytest.raises(ValueError, match=r"p_out must have shape \(B, 1, H, W\), got \(1, 2, 3, 3\)"):
            mixture_sigma_nll(pred, torch.rand(1, 2, 3, 3), pred, 0.5, 3.0)
        with pytest.raises(TypeError, match="target must be a floating-point tensor"):
            mixture_sigma_nll(pred, pred, torch.zeros(1, 1, 3, 3, dtype=torch.long), 0.5, 3.0)
        with pytest.raises(ValueError, match=r"mask must have shape \(1, 1, 3, 3\), got \(1, 1, 3, 2\)"):
            mixture_sigma_nll(pred, pred, pred, 0.5, 3.0, mask=torch.ones(1, 1, 3, 2, dtype=torch.bool))
        with pytest.raises(ValueError, match="max_residual must be > 0.0, got 0.0"):
            mixture_sigma_nll(pred, pred, pred, 0.5, 3.0, max_residual=0.0)
        with pytest.raises(ValueError, match="sigma_in must be a finite number, got nan"):
            MixtureSigmaNLL(float("nan"), 3.0)
        with pytest.raises(ValueError, match="max_residual must be > 0.0"):
            MixtureSigmaNLL(0.5, 3.0, max_residual=-1.0)

    def test_gradcheck(self, device):
        pred = torch.rand(1, 1, 3, 3, device=device, dtype=torch.float64, requires_grad=True)
        p_out = torch.rand(1, 1, 3, 3, device=device, dtype=torch.float64, requires_grad=True)
        target = torch.rand(1, 1, 3, 3, device=device, dtype=torch.float64)
        assert torch.autograd.gradcheck(lambda a, b: mixture_sigma_nll(a, b, target, 0.5, 3.0), (pred, p_out))

    def test_module_equals_function(self, device, dtype):
        prediction, p_out, target = maps(2, 4, 5, device, dtype)
        target[0, 0, 1, 1] = float("inf")
        mask = torch.rand(2, 1, 4, 5, device=device) > 0.3
        loss = MixtureSigmaNLL(0.4, 6.0, max_residual=3.0)
        torch.testing.assert_close(
            loss(prediction, p_out, target, mask), mixture_sigma_nll(prediction, p_out, target, 0.4, 6.0, mask, 3.0)
        )
        torch.testing.assert_close(
            loss(prediction, p_out, target, sigma_in=1.0, sigma_out=2.0),
            mixture_sigma_nll(prediction, p_out, target, 1.0, 2.0, max_residual=3.0),
        )

    def test_dynamo(self, device, dtype, torch_optimizer):
        loss = MixtureSigmaNLL(0.5, 3.0)
        compiled = torch_optimizer(loss, fullgraph=True)
        prediction, p_out, target = maps(2, 3, 4, device, dtype)
        target[1, 0, 2, 3] = float("nan")
        torch.testing.assert_close(compiled(prediction, p_out, target), loss(prediction, p_out, target))


def reference_nll(prediction, p_out, target, sigma_in, sigma_out, mask=None, max_residual=None):
    """Eq. 6 as the loss computed it before from_logits and residual_tail existed."""
    valid = torch.isfinite(target)
    if mask is not None:
        valid = valid & (mask > 0)
    sigma = mixture_sigma(p_out, sigma_in, sigma_out)
    residual = torch.where(valid, target - prediction, torch.zeros_like(prediction))
    if max_residual is not None:
        residual = residual.clamp(-max_residual, max_residual)
    nll = torch.log(sigma) + 0.5 * (residual / sigma) ** 2 + 0.5 * math.log(2.0 * math.pi)
    weight = valid.to(nll.dtype)
    return (nll * weight).sum() / weight.sum().clamp_min(1.0)


class TestDefaultsUnchanged:
    @pytest.mark.parametrize("max_residual", [None, 2.0])
    def test_bit_identical_to_eq6_as_before(self, max_residual, dtype):
        prediction, p_out, target = maps(2, 5, 6, "cpu", dtype)
        target[0, 0, 1, 1] = float("nan")
        mask = torch.rand(2, 1, 5, 6) > 0.2
        prediction.requires_grad_(True)
        p_out.requires_grad_(True)
        got = mixture_sigma_nll(prediction, p_out, target, 0.3, 6.0, mask, max_residual)
        want = reference_nll(prediction, p_out, target, 0.3, 6.0, mask, max_residual)
        assert torch.equal(got, want)
        got_grads = torch.autograd.grad(got, (prediction, p_out))
        for g, w in zip(got_grads, torch.autograd.grad(want, (prediction, p_out)), strict=True):
            assert torch.equal(g, w)


class TestFromLogits:
    def test_equals_the_probability_form(self, device, dtype):
        prediction, _, target = maps(2, 4, 5, device, dtype)
        logits = torch.randn(2, 1, 4, 5, device=device, dtype=dtype) * 3
        got = mixture_sigma_nll(prediction, logits, target, 0.4, 6.0, max_residual=3.0, from_logits=True)
        want = mixture_sigma_nll(prediction, torch.sigmoid(logits), target, 0.4, 6.0, max_residual=3.0)
        torch.testing.assert_close(got, want)

    def test_log_sigma_matches_the_mixture(self, dtype):
        logits = torch.linspace(-8, 8, 17, dtype=dtype)
        torch.testing.assert_close(
            mixture_log_sigma(logits, 0.25, 8.0), torch.log(mixture_sigma(torch.sigmoid(logits), 0.25, 8.0))
        )

    @pytest.mark.parametrize("logit", [-30.0, 30.0, -80.0, 80.0])
    def test_stable_at_extreme_logits(self, logit):
        # float32 against a float64 evaluation of the same formula; at large positive logits
        # the probability form's gradient is exactly 0 (sigmoid rounds to 1: p_out stuck), the logit form's is not
        prediction = torch.zeros(1, 1, 2, 2)
        target = torch.tensor([[[[0.1, 0.5], [3.0, 20.0]]]])
        grads, values = [], []
        for dtype in (torch.float32, torch.float64):
            z = torch.full((1, 1, 2, 2), logit, dtype=dtype, requires_grad=True)
            loss = mixture_sigma_nll(prediction.to(dtype), z, target.to(dtype), 0.25, 8.0, from_logits=True)
            loss.backward()
            values.append(loss.detach().double())
            grads.append(z.grad.double())
        assert torch.isfinite(values[0]) and torch.isfinite(grads[0]).all()
        torch.testing.assert_close(values[0], values[1], rtol=1e-6, atol=0)
        torch.testing.assert_close(grads[0], grads[1], rtol=1e-4, atol=0)
        assert (grads[0] != 0).all()
        z = torch.full((1, 1, 2, 2), logit, requires_grad=True)
        mixture_sigma_nll(prediction, torch.sigmoid(z), target, 0.25, 8.0).backward()
        assert (z.grad == 0).all() == (logit > 0)

    def test_gradcheck(self):
        pred = torch.rand(1, 1, 3, 3, dtype=torch.float64, requires_grad=True)
        logits = (torch.randn(1, 1, 3, 3, dtype=torch.float64) * 4).requires_grad_(True)
        target = torch.rand(1, 1, 3, 3, dtype=torch.float64) * 6
        assert torch.autograd.gradcheck(
            lambda a, b: mixture_sigma_nll(
                a, b, target, 0.5, 3.0, max_residual=2.0, from_logits=True, residual_tail="linear"
            ),
            (pred, logits),
        )

    def test_with_the_heads_logits(self):
        from kstereo.layers import SeparableOutlierHead

        features = torch.rand(1, 25, 6, 7)
        head = SeparableOutlierHead(25)
        logits_head = SeparableOutlierHead(25, return_logits=True)
        logits_head.load_state_dict(head.state_dict())
        prediction, target = torch.zeros(1, 1, 6, 7), torch.rand(1, 1, 6, 7)
        torch.testing.assert_close(
            MixtureSigmaNLL(0.3, 5.0, from_logits=True)(prediction, logits_head(features), target),
            MixtureSigmaNLL(0.3, 5.0)(prediction, head(features), target),
        )


class TestLinearTail:
    def test_value_continues_as_huber(self):
        prediction = torch.zeros(1, 1, 1, 3, requires_grad=True)
        target = torch.tensor([[[[1.0, 2.0, 10.0]]]])
        p_out = torch.zeros_like(target)
        loss = mixture_sigma_nll(prediction, p_out, target, 0.5, 5.0, max_residual=2.0, residual_tail="linear")
        quad = [0.5 * (1.0 / 0.5) ** 2, 0.5 * (2.0 / 0.5) ** 2, (2.0 * 10.0 - 0.5 * 2.0**2) / 0.5**2]
        want = math.log(0.5) + 0.5 * math.log(2 * math.pi) + sum(quad) / 3
        assert math.isclose(float(loss.detach()), want, rel_tol=1e-6)
        loss.backward()
        # d/dpred of the mean: -r / sigma^2 inside, -m / sigma^2 past the clip (not 0 as with "clip")
        torch.testing.assert_close(prediction.grad.flatten(), torch.tensor([-4.0, -8.0, -8.0]) / 3)

    def test_inside_the_clip_it_is_the_clipped_loss(self, dtype):
        prediction, p_out, target = maps(2, 4, 5, "cpu", dtype)
        small = prediction + (target - prediction).clamp(-1.5, 1.5)  # every |residual| <= 1.5 < 2
        linear = mixture_sigma_nll(prediction, p_out, small, 0.3, 6.0, max_residual=2.0, residual_tail="linear")
        torch.testing.assert_close(linear, mixture_sigma_nll(prediction, p_out, small, 0.3, 6.0, max_residual=2.0))

    def test_module_equals_function(self, device, dtype):
        prediction, logits, target = maps(2, 4, 5, device, dtype)
        mask = torch.rand(2, 1, 4, 5, device=device) > 0.3
        loss = MixtureSigmaNLL(0.4, 6.0, max_residual=3.0, from_logits=True, residual_tail="linear")
        want = mixture_sigma_nll(
            prediction, logits, target, 0.4, 6.0, mask, 3.0, from_logits=True, residual_tail="linear"
        )
        torch.testing.assert_close(loss(prediction, logits, target, mask), want, atol=0, rtol=0)
        assert repr(loss).endswith("max_residual=3.0, residual_tail='linear', from_logits=True)")

    def test_exception(self):
        pred = torch.rand(1, 1, 3, 3)
        with pytest.raises(ValueError, match='residual_tail must be "clip" or "linear", got \'huber\''):
            mixture_sigma_nll(pred, pred, pred, 0.5, 3.0, max_residual=1.0, residual_tail="huber")
        with pytest.raises(ValueError, match='residual_tail="linear" needs a max_residual'):
            MixtureSigmaNLL(0.5, 3.0, residual_tail="linear")

    def test_dynamo(self, torch_optimizer):
        loss = MixtureSigmaNLL(0.5, 3.0, max_residual=2.0, from_logits=True, residual_tail="linear")
        compiled = torch_optimizer(loss, fullgraph=True)
        prediction, logits, target = maps(2, 3, 4, "cpu", torch.float32)
        prediction.requires_grad_(True)
        torch.testing.assert_close(compiled(prediction, logits, target), loss(prediction, logits, target))
        compiled(prediction, logits, target).backward()
        assert torch.isfinite(prediction.grad).all()
