import math

import pytest
import torch

from kstereo.losses import InlierReward, MixtureSigmaNLL, SigmaSchedule, adaptive_ramp, mixture_sigma_nll


def paper_sigma(e, sigma_0, sigma_f, e_t, e_f):
    ramp = (min(e_f, e) - e_t) / (e_f - e_t) if e > e_t else 0.0
    return sigma_0 + ramp * (sigma_f - sigma_0)


@pytest.mark.parametrize("epoch", [0, 3, 5, 6.5, 8, 10, 40])
def test_schedule_matches_paper(epoch):
    schedule = SigmaSchedule(sigma_0=2.0, sigma_f=0.25, e_t=5, e_f=10)
    assert math.isclose(schedule(epoch), paper_sigma(epoch, 2.0, 0.25, 5, 10))


def test_schedule_regions():
    schedule = SigmaSchedule(1.0, 3.0, e_t=2, e_f=4)
    assert schedule(1) == 1.0 and schedule(3) == 2.0 and schedule(4) == 3.0 and schedule(100) == 3.0


def test_schedule_errors():
    with pytest.raises(ValueError, match="e_f"):
        SigmaSchedule(1.0, 2.0, e_t=4, e_f=4)
    with pytest.raises(ValueError, match="sigma_0 must be > 0"):
        SigmaSchedule(0.0, 2.0, e_t=1, e_f=4)
    with pytest.raises(ValueError, match="finite"):
        adaptive_ramp(float("nan"), 1, 2)


def test_inlier_reward_fading_and_printed():
    p_out = torch.full((2, 1, 4, 4), 0.5)
    fading, printed = InlierReward(4.0, 2, 6), InlierReward(4.0, 2, 6, fading=False)
    assert float(fading(p_out, 0)) == 2.0 and float(fading(p_out, 10)) == 0.0
    assert float(printed(p_out, 0)) == 0.0 and float(printed(p_out, 10)) == 2.0
    assert float(fading(p_out, 4)) == float(printed(p_out, 4)) == 1.0


def test_nll_value_and_mixture():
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


def test_nll_masks_invalid_ground_truth():
    pred = torch.zeros(1, 1, 2, 2, requires_grad=True)
    target = torch.tensor([[[[1.0, float("inf")], [float("nan"), 1.0]]]])
    loss = mixture_sigma_nll(pred, torch.zeros_like(pred), target, 1.0, 5.0)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(pred.grad).all()
    assert pred.grad[0, 0, 0, 1] == 0 and pred.grad[0, 0, 1, 0] == 0
    empty = mixture_sigma_nll(pred, torch.zeros_like(pred), torch.full_like(target, float("inf")), 1.0, 5.0)
    assert float(empty) == 0.0


def test_nll_outlier_prefers_high_p_out():
    pred, target = torch.zeros(1, 1, 1, 1), torch.full((1, 1, 1, 1), 10.0)
    p = torch.tensor([[[[0.5]]]], requires_grad=True)
    mixture_sigma_nll(pred, p, target, 0.3, 5.0).backward()
    assert p.grad < 0  # a large error pushes p_out up
    p.grad = None
    mixture_sigma_nll(pred, p, pred.clone(), 0.3, 5.0).backward()
    assert p.grad > 0  # a correct pixel pushes p_out down


def test_nll_gradcheck_and_errors():
    pred = torch.rand(1, 1, 3, 3, dtype=torch.float64, requires_grad=True)
    p_out = torch.rand(1, 1, 3, 3, dtype=torch.float64, requires_grad=True)
    target = torch.rand(1, 1, 3, 3, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda a, b: mixture_sigma_nll(a, b, target, 0.5, 3.0), (pred, p_out))
    with pytest.raises(ValueError, match="sigma_in must be > 0"):
        mixture_sigma_nll(pred, p_out, target, 0.0, 3.0)
    with pytest.raises(ValueError, match="same shape"):
        mixture_sigma_nll(pred, p_out[..., :2], target, 0.5, 3.0)
