import math

import pytest
import torch

from kstereo.losses import InlierReward, SigmaSchedule, adaptive_ramp


def paper_sigma(e, sigma_0, sigma_f, e_t, e_f):
    ramp = (min(e_f, e) - e_t) / (e_f - e_t) if e > e_t else 0.0
    return sigma_0 + ramp * (sigma_f - sigma_0)


class TestAdaptiveRamp:
    @pytest.mark.parametrize(("epoch", "want"), [(0, 0.0), (2, 0.0), (3, 0.25), (5.0, 0.75), (6, 1.0), (1e6, 1.0)])
    def test_values(self, epoch, want):
        assert adaptive_ramp(epoch, 2, 6) == want

    def test_exception(self):
        with pytest.raises(ValueError, match="finite"):
            adaptive_ramp(float("nan"), 1, 2)
        with pytest.raises(ValueError, match="e_f .* must be greater than e_t .*, got e_t=3, e_f=2"):
            adaptive_ramp(0, 3, 2)
        with pytest.raises(ValueError, match="e_t must be >= 0.0, got -1"):
            adaptive_ramp(0, -1, 2)
        with pytest.raises(TypeError, match="epoch must be a number, got str"):
            adaptive_ramp("1", 1, 2)


class TestSigmaSchedule:
    @pytest.mark.parametrize("epoch", [0, 3, 5, 6.5, 8, 10, 40])
    def test_matches_paper(self, epoch):
        schedule = SigmaSchedule(sigma_0=2.0, sigma_f=0.25, e_t=5, e_f=10)
        assert math.isclose(schedule(epoch), paper_sigma(epoch, 2.0, 0.25, 5, 10))

    def test_regions(self):
        schedule = SigmaSchedule(1.0, 3.0, e_t=2, e_f=4)
        assert schedule(1) == 1.0 and schedule(3) == 2.0 and schedule(4) == 3.0 and schedule(100) == 3.0

    def test_is_monotone_between_its_ends(self):
        values = [SigmaSchedule(2.0, 0.25, 5, 10)(e / 4) for e in range(0, 60)]
        assert all(a >= b for a, b in zip(values, values[1:], strict=False))
        assert values[0] == 2.0 and values[-1] == 0.25

    def test_exception(self):
        with pytest.raises(ValueError, match="e_f"):
            SigmaSchedule(1.0, 2.0, e_t=4, e_f=4)
        with pytest.raises(ValueError, match="sigma_0 must be > 0"):
            SigmaSchedule(0.0, 2.0, e_t=1, e_f=4)
        with pytest.raises(ValueError, match="sigma_f must be > 0.0, got -2.0"):
            SigmaSchedule(1.0, -2.0, e_t=1, e_f=4)
        with pytest.raises(ValueError, match="epoch must be a finite number, got inf"):
            SigmaSchedule(1.0, 2.0, e_t=1, e_f=4)(float("inf"))

    def test_repr(self):
        assert repr(SigmaSchedule(1.0, 2.0, 1, 4)) == "SigmaSchedule(sigma_0=1.0, sigma_f=2.0, e_t=1.0, e_f=4.0)"


class TestInlierReward:
    def test_fading_and_printed(self):
        p_out = torch.full((2, 1, 4, 4), 0.5)
        fading, printed = InlierReward(4.0, 2, 6), InlierReward(4.0, 2, 6, fading=False)
        assert float(fading(p_out, 0)) == 2.0 and float(fading(p_out, 10)) == 0.0
        assert float(printed(p_out, 0)) == 0.0 and float(printed(p_out, 10)) == 2.0
        assert float(fading(p_out, 4)) == float(printed(p_out, 4)) == 1.0

    def test_smoke(self, device, dtype):
        p_out = torch.rand(2, 1, 3, 4, device=device, dtype=dtype)
        reward = InlierReward(2.0, 1, 3)(p_out, 0)
        assert reward.shape == () and reward.dtype == dtype and reward.device.type == device.type
        torch.testing.assert_close(reward, 2.0 * p_out.mean())

    def test_mask_averages_the_kept_pixels(self, device, dtype):
        p_out = torch.rand(2, 1, 3, 4, device=device, dtype=dtype)
        mask = torch.rand(2, 1, 3, 4, device=device) > 0.5
        mask[0, 0, 0, 0] = True
        reward = InlierReward(3.0, 1, 3)
        torch.testing.assert_close(reward(p_out, 0, mask), 3.0 * p_out[mask].mean())
        torch.testing.assert_close(reward(p_out, 0, mask.to(dtype)), 3.0 * p_out[mask].mean())
        assert float(reward(p_out, 0, torch.zeros_like(mask))) == 0.0  # no pixel: no reward, not NaN

    def test_gradient_pushes_every_pixel_down(self, device):
        p_out = torch.rand(1, 1, 2, 5, device=device, dtype=torch.float64, requires_grad=True)
        InlierReward(2.0, 1, 3)(p_out, 2).backward()  # factor 0.5 at epoch 2
        torch.testing.assert_close(p_out.grad, torch.full_like(p_out, 0.5 * 2.0 / 10))

    def test_gradcheck(self, device):
        p_out = torch.rand(1, 1, 3, 3, device=device, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda p: InlierReward(2.0, 1, 5)(p, 2.5), (p_out,))

    def test_exception(self):
        with pytest.raises(ValueError, match="weight must be >= 0.0, got -1.0"):
            InlierReward(-1.0, 1, 2)
        with pytest.raises(ValueError, match="e_f .* must be greater than e_t"):
            InlierReward(1.0, 2, 1)
        with pytest.raises(TypeError, match="p_out must be a floating-point tensor"):
            InlierReward(1.0, 1, 2)(torch.zeros(1, 1, 2, 2, dtype=torch.long), 0)
        with pytest.raises(ValueError, match="epoch must be a finite number"):
            InlierReward(1.0, 1, 2)(torch.zeros(1, 1, 2, 2), float("nan"))

    def test_dynamo(self, device, dtype, torch_optimizer):
        reward = InlierReward(2.0, 1, 3)
        compiled = torch_optimizer(reward, fullgraph=True)
        p_out = torch.rand(2, 1, 3, 4, device=device, dtype=dtype)
        torch.testing.assert_close(compiled(p_out, 2), reward(p_out, 2))
