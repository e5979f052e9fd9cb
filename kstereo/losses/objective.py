"""The adaptive training objective as one module: scheduled mixture-sigma NLL plus inlier reward.

:class:`~kstereo.training.RefinerModule` trains with it; any plain PyTorch loop can too.
"""

from __future__ import annotations

import torch
from torch import nn

from kstereo.losses.mixture_nll import MixtureSigmaNLL
from kstereo.losses.schedule import InlierReward, SigmaSchedule

__all__ = ["AdaptiveMixtureLoss"]


class AdaptiveMixtureLoss(nn.Module):
    r"""Mixture-sigma NLL with scheduled sigmas, plus the fading inlier reward, at an epoch.

    At epoch :math:`e` (fractional epochs are fine: ``step / steps_per_epoch``) both standard
    errors follow :class:`~kstereo.losses.SigmaSchedule` from ``sigma_0`` to their final
    values between ``e_t`` and ``e_f``, and :class:`~kstereo.losses.InlierReward` adds
    :math:`\mathrm{factor}(e)\,\lambda\,\bar p_{out}` over the masked pixels.

    Args:
        sigma_in: final inlier standard error (px): the accuracy the network should reach.
        sigma_out: final outlier standard error (px): the size of a typical gross error.
        sigma_0: common starting value of both (px): the network's error scale at the start;
            ``None`` holds each at its final value from the first step (no burn-in; the
            reward keeps its schedule).
        e_t: first epoch of the transition.
        e_f: first epoch after it.
        reward_weight: :math:`\lambda` of the inlier reward.
        reward_fading: ``1 - ramp`` (default) or the printed ``ramp``.
        max_residual: clip of the NLL residual (px), or ``None``.
        residual_tail: ``"clip"`` or ``"linear"`` past ``max_residual``
            (see :func:`~kstereo.losses.mixture_sigma_nll`).
        from_logits: the second input is the outlier head's logit (the reward then uses its
            sigmoid).
        outlier_branch: ``False`` for a network without outlier estimate: both sigmas follow
            the ``sigma_in`` schedule and the reward is 0.

    Shape:
        - Input: prediction, p_out (or logits), target (and optional mask) :math:`(B, 1, H, W)`
        - Output: a dict of scalars ``loss`` (``nll + reward``), ``nll``, ``reward``

    Example:
        >>> objective = AdaptiveMixtureLoss(0.25, 8.0, sigma_0=1.0, e_t=1, e_f=3, reward_weight=2.0)
        >>> objective.sigmas(0), objective.sigmas(2), objective.sigmas(3)
        ((1.0, 1.0), (0.625, 4.5), (0.25, 8.0))
        >>> AdaptiveMixtureLoss(0.25, 8.0, sigma_0=None, e_t=1, e_f=3, reward_weight=2.0).sigmas(0)
        (0.25, 8.0)
        >>> x = torch.zeros(1, 1, 4, 4)
        >>> terms = objective(x, torch.full_like(x, 0.5), x, epoch=0)
        >>> round(float(terms["reward"]), 3), round(float(terms["loss"] - terms["nll"]), 3)
        (1.0, 1.0)
    """

    def __init__(
        self,
        sigma_in: float,
        sigma_out: float,
        sigma_0: float | None,
        e_t: float,
        e_f: float,
        reward_weight: float,
        reward_fading: bool = True,
        max_residual: float | None = None,
        residual_tail: str = "clip",
        from_logits: bool = False,
        outlier_branch: bool = True,
    ) -> None:
        super().__init__()
        self.nll = MixtureSigmaNLL(
            sigma_in, sigma_out, max_residual, from_logits=from_logits, residual_tail=residual_tail
        )
        self.schedule_in = SigmaSchedule(sigma_in if sigma_0 is None else sigma_0, sigma_in, e_t, e_f)
        self.schedule_out = SigmaSchedule(sigma_out if sigma_0 is None else sigma_0, sigma_out, e_t, e_f)
        self.reward = InlierReward(reward_weight, e_t, e_f, fading=reward_fading)
        self.outlier_branch = bool(outlier_branch)

    def sigmas(self, epoch: float) -> tuple[float, float]:
        """``(sigma_in, sigma_out)`` at ``epoch``; without outlier branch both follow ``sigma_in``."""
        if not self.outlier_branch:
            return self.schedule_in(epoch), self.schedule_in(epoch)
        return self.schedule_in(epoch), self.schedule_out(epoch)

    def forward(
        self,
        prediction: torch.Tensor,
        p_out: torch.Tensor,
        target: torch.Tensor,
        epoch: float,
        mask: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        sigma_in, sigma_out = self.sigmas(epoch)
        nll = self.nll(prediction, p_out, target, mask, sigma_in, sigma_out)
        if self.outlier_branch:
            p = torch.sigmoid(p_out) if self.nll.from_logits else p_out
            reward = self.reward(p, epoch, None if mask is None else mask.to(p))
        else:
            reward = nll * 0
        return {"loss": nll + reward, "nll": nll, "reward": reward}

    def extra_repr(self) -> str:
        return f"outlier_branch={self.outlier_branch}"
