"""The adaptive training scheme of the supplementary material: sigma ramps and inlier reward."""

from __future__ import annotations

import torch
from torch import nn

from kstereo.core.checks import check_finite_number, check_float_tensor

__all__ = ["InlierReward", "SigmaSchedule", "adaptive_ramp"]


def _check_epochs(e_t: float, e_f: float) -> None:
    check_finite_number(e_t, "e_t", minimum=0.0)
    check_finite_number(e_f, "e_f", minimum=0.0)
    if e_f <= e_t:
        raise ValueError(f"e_f (end of the transition) must be greater than e_t (its start), got e_t={e_t}, e_f={e_f}")


def adaptive_ramp(epoch: float, e_t: float, e_f: float) -> float:
    r"""The transition factor :math:`[e > e_t] \, (\min(e_f, e) - e_t) / (e_f - e_t)`.

    0 until ``e_t``, linear to 1 at ``e_f``, 1 after.

    Example:
        >>> [adaptive_ramp(e, 2, 6) for e in (0, 2, 4, 6, 9)]
        [0.0, 0.0, 0.5, 1.0, 1.0]
    """
    _check_epochs(e_t, e_f)
    check_finite_number(epoch, "epoch")
    if epoch <= e_t:
        return 0.0
    return (min(e_f, epoch) - e_t) / (e_f - e_t)


class SigmaSchedule(nn.Module):
    r"""Adaptive standard error: :math:`\sigma(e) = \sigma_0 + \mathrm{ramp}(e) (\sigma_f - \sigma_0)`.

    Starting both :math:`\sigma_{in}` and :math:`\sigma_{out}` at one value :math:`\sigma_0`
    trains the regression while the outlier classifier has nothing to gain, then moves each
    to its final value between epochs ``e_t`` and ``e_f``.

    Args:
        sigma_0: value before ``e_t``.
        sigma_f: value from ``e_f`` on.
        e_t: first epoch of the transition.
        e_f: first epoch after it.

    Example:
        >>> schedule = SigmaSchedule(sigma_0=1.0, sigma_f=0.2, e_t=2, e_f=4)
        >>> [round(schedule(e), 3) for e in (0, 3, 10)]
        [1.0, 0.6, 0.2]
    """

    def __init__(self, sigma_0: float, sigma_f: float, e_t: float, e_f: float) -> None:
        super().__init__()
        check_finite_number(sigma_0, "sigma_0", minimum=0.0, strict=True)
        check_finite_number(sigma_f, "sigma_f", minimum=0.0, strict=True)
        _check_epochs(e_t, e_f)
        self.sigma_0, self.sigma_f, self.e_t, self.e_f = float(sigma_0), float(sigma_f), float(e_t), float(e_f)

    def forward(self, epoch: float) -> float:
        return self.sigma_0 + adaptive_ramp(epoch, self.e_t, self.e_f) * (self.sigma_f - self.sigma_0)

    def extra_repr(self) -> str:
        return f"sigma_0={self.sigma_0}, sigma_f={self.sigma_f}, e_t={self.e_t}, e_f={self.e_f}"


class InlierReward(nn.Module):
    r"""Penalty :math:`\mathrm{factor}(e) \, \lambda \, \bar p_{out}` that rewards inliers early on.

    The supplementary material prints ``factor = ramp(e)``, which grows from 0 to 1, but says
    the reward "converges towards 0" and that "the final epochs still use only the Bayesian
    model": both hold only for the fading factor ``1 - ramp(e)``, our default
    (``fading=True``). ``fading=False`` gives the printed formula.

    Args:
        weight: :math:`\lambda`.
        e_t: first epoch of the transition.
        e_f: first epoch after it.
        fading: use ``1 - ramp(e)`` (default) or the printed ``ramp(e)``.

    Shape:
        - Input: p_out :math:`(B, 1, H, W)` (any shape), the epoch
        - Output: scalar

    Example:
        >>> reward = InlierReward(weight=2.0, e_t=1, e_f=3)
        >>> [reward.factor(e) for e in (0, 2, 5)]
        [1.0, 0.5, 0.0]
        >>> float(reward(torch.full((1, 1, 2, 2), 0.25), epoch=0))
        0.5
    """

    def __init__(self, weight: float, e_t: float, e_f: float, fading: bool = True) -> None:
        super().__init__()
        check_finite_number(weight, "weight", minimum=0.0)
        _check_epochs(e_t, e_f)
        self.weight, self.e_t, self.e_f, self.fading = float(weight), float(e_t), float(e_f), bool(fading)

    def factor(self, epoch: float) -> float:
        ramp = adaptive_ramp(epoch, self.e_t, self.e_f)
        return 1.0 - ramp if self.fading else ramp

    def forward(self, p_out: torch.Tensor, epoch: float, mask: torch.Tensor | None = None) -> torch.Tensor:
        check_float_tensor(p_out, "p_out")
        mean = p_out.mean() if mask is None else (p_out * mask).sum() / mask.sum().clamp_min(1)
        return self.factor(epoch) * self.weight * mean

    def extra_repr(self) -> str:
        return f"weight={self.weight}, e_t={self.e_t}, e_f={self.e_f}, fading={self.fading}"
