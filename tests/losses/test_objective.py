import pytest
import torch

from kstereo.losses import AdaptiveMixtureLoss, InlierReward, MixtureSigmaNLL, SigmaSchedule


def maps(seed=0):
    g = torch.Generator().manual_seed(seed)
    prediction = torch.rand(2, 1, 5, 6, generator=g) * 10
    return prediction, torch.rand(2, 1, 5, 6, generator=g), prediction + torch.randn(2, 1, 5, 6, generator=g) * 2


class TestAdaptiveMixtureLoss:
    def test_smoke(self):
        objective = AdaptiveMixtureLoss(0.25, 8.0, 1.0, 3, 15, 2.0)
        terms = objective(*maps(), epoch=0)
        assert set(terms) == {"loss", "nll", "reward"} and all(t.dim() == 0 for t in terms.values())
        assert "outlier_branch=True" in repr(objective)

    @pytest.mark.parametrize("epoch", [0, 3, 4.5, 9, 15, 40])
    def test_is_the_schedule_the_nll_and_the_reward(self, epoch):
        objective = AdaptiveMixtureLoss(0.25, 8.0, 1.0, 3, 15, 2.0, max_residual=4.0)
        prediction, p_out, target = maps()
        mask = torch.rand(2, 1, 5, 6) > 0.2
        sigma_in, sigma_out = SigmaSchedule(1.0, 0.25, 3, 15)(epoch), SigmaSchedule(1.0, 8.0, 3, 15)(epoch)
        nll = MixtureSigmaNLL(0.25, 8.0, 4.0)(prediction, p_out, target, mask, sigma_in, sigma_out)
        reward = InlierReward(2.0, 3, 15)(p_out, epoch, mask.to(p_out))
        terms = objective(prediction, p_out, target, epoch, mask)
        assert objective.sigmas(epoch) == (sigma_in, sigma_out)
        assert torch.equal(terms["nll"], nll) and torch.equal(terms["reward"], reward)
        assert torch.equal(terms["loss"], nll + reward)

    def test_without_outlier_branch(self):
        objective = AdaptiveMixtureLoss(0.25, 8.0, 1.0, 3, 15, 2.0, outlier_branch=False)
        assert objective.sigmas(20) == (0.25, 0.25)
        terms = objective(*maps(), epoch=0)
        assert terms["reward"] == 0 and torch.equal(terms["loss"], terms["nll"])

    def test_from_logits_rewards_the_sigmoid(self):
        prediction, p_out, target = maps()
        logits = torch.logit(p_out)
        plain = AdaptiveMixtureLoss(0.25, 8.0, 1.0, 3, 15, 2.0)(prediction, p_out, target, 1)
        logit = AdaptiveMixtureLoss(0.25, 8.0, 1.0, 3, 15, 2.0, from_logits=True)(prediction, logits, target, 1)
        for key in plain:
            torch.testing.assert_close(logit[key], plain[key])

    def test_plain_loop_trains(self):
        # a per-pixel delta and logit trained with fractional epochs, as a user's loop would
        torch.manual_seed(0)
        target = torch.randn(1, 1, 8, 8) * 0.3
        target[..., :2, :] += 15.0  # gross errors the regression cannot explain
        delta = torch.zeros(1, 1, 8, 8, requires_grad=True)
        logits = torch.full((1, 1, 8, 8), -4.0, requires_grad=True)
        objective = AdaptiveMixtureLoss(
            0.25, 8.0, 1.0, 1, 3, 0.5, max_residual=4.0, residual_tail="linear", from_logits=True
        )
        optimizer = torch.optim.Adam([delta, logits], lr=0.1)
        steps_per_epoch = 50
        for step in range(4 * steps_per_epoch):
            terms = objective(delta, logits, target, epoch=step / steps_per_epoch)
            optimizer.zero_grad()
            terms["loss"].backward()
            optimizer.step()
        p_out = torch.sigmoid(logits.detach())
        assert p_out[..., :2, :].min() > 0.5 > 0.2 > p_out[..., 2:, :].max()  # the outliers are found
        assert (delta.detach() - target)[..., 2:, :].abs().mean() < 0.05  # and the inliers fitted

    def test_exception(self):
        with pytest.raises(ValueError, match="e_f .* must be greater than e_t"):
            AdaptiveMixtureLoss(0.25, 8.0, 1.0, 5, 5, 2.0)
        with pytest.raises(ValueError, match="sigma_0 must be > 0.0, got 0.0"):
            AdaptiveMixtureLoss(0.25, 8.0, 0.0, 3, 15, 2.0)
        with pytest.raises(ValueError, match='residual_tail="linear" needs a max_residual'):
            AdaptiveMixtureLoss(0.25, 8.0, 1.0, 3, 15, 2.0, residual_tail="linear")

    def test_dynamo(self, torch_optimizer):
        objective = AdaptiveMixtureLoss(0.25, 8.0, 1.0, 3, 15, 2.0, max_residual=4.0)
        compiled = torch_optimizer(objective, fullgraph=True)
        prediction, p_out, target = maps()
        torch.testing.assert_close(compiled(prediction, p_out, target, 5.0), objective(prediction, p_out, target, 5.0))
