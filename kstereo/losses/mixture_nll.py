"""Gaussian negative log-likelihood with an inlier/outlier mixture of standard errors (eq. 6)."""

from __future__ import annotations

import math

import torch
from torch import nn

from kstereo.core.checks import check_finite_number, check_float_tensor, check_shape

__all__ = ["MixtureSigmaNLL", "mixture_sigma", "mixture_sigma_nll"]

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def mixture_sigma(p_out: torch.Tensor, sigma_in: float, sigma_out: float) -> torch.Tensor:
    r""":math:`\sigma = \sigma_{in} + (\sigma_{out} - \sigma_{in}) p_{out}`.

    Example:
        >>> mixture_sigma(torch.tensor([0.0, 0.5, 1.0]), 0.25, 4.25).tolist()
        [0.25, 2.25, 4.25]
    """
    return sigma_in + (sigma_out - sigma_in) * p_out


def mixture_sigma_nll(
    prediction: torch.Tensor,
    p_out: torch.Tensor,
    target: torch.Tensor,
    sigma_in: float,
    sigma_out: float,
    mask: torch.Tensor | None = None,
    max_residual: float | None = None,
) -> torch.Tensor:
    r"""Mean NLL of ``target`` under :math:`\mathcal{N}(\text{prediction}, \sigma^2)`, eq. 6.

    .. math::
        \ell = \log \sigma + \frac{(d - \hat d)^2}{2 \sigma^2} + \tfrac{1}{2}\log 2\pi,
        \quad \sigma = \sigma_{in} + (\sigma_{out} - \sigma_{in})\, p_{out}

    averaged over pixels whose ground truth is valid: ``mask`` true and ``target`` finite.
    With no valid pixel the result is 0 (and its gradient too), not NaN.

    Args:
        prediction: refined disparity :math:`d_{raw} + \delta`.
        p_out: outlier probability in ``[0, 1]``.
        target: ground-truth disparity; ``inf``/``nan`` mark missing values.
        sigma_in: inlier standard error (px).
        sigma_out: outlier standard error (px).
        mask: optional bool/float mask of pixels to use.
        max_residual: clip ``|target - prediction|`` at this value (px). Errors beyond it
            (a wrong integer match tens of pixels off) then pull only on ``p_out``, never on
            the regression, which could not correct them anyway. ``None`` is eq. 6 as printed.

    Shape:
        - prediction, p_out, target, mask: :math:`(B, 1, H, W)`
        - Output: scalar

    Example:
        >>> pred = torch.zeros(1, 1, 2, 2)
        >>> round(float(mixture_sigma_nll(pred, torch.zeros_like(pred), pred, 1.0, 5.0)), 4)
        0.9189
    """
    for name, t in (("prediction", prediction), ("p_out", p_out), ("target", target)):
        check_shape(t, name, ["B", "1", "H", "W"])
        check_float_tensor(t, name)
    if prediction.shape != p_out.shape or prediction.shape != target.shape:
        raise ValueError(
            "prediction, p_out and target must have the same shape, got "
            f"{tuple(prediction.shape)}, {tuple(p_out.shape)} and {tuple(target.shape)}"
        )
    check_finite_number(sigma_in, "sigma_in", minimum=0.0, strict=True)
    check_finite_number(sigma_out, "sigma_out", minimum=0.0, strict=True)
    valid = torch.isfinite(target)
    if mask is not None:
        if mask.shape != target.shape:
            raise ValueError(f"mask must have shape {tuple(target.shape)}, got {tuple(mask.shape)}")
        valid = valid & (mask > 0)
    sigma = mixture_sigma(p_out, sigma_in, sigma_out)
    residual = torch.where(valid, target - prediction, torch.zeros_like(prediction))
    if max_residual is not None:
        check_finite_number(max_residual, "max_residual", minimum=0.0, strict=True)
        residual = residual.clamp(-max_residual, max_residual)
    nll = torch.log(sigma) + 0.5 * (residual / sigma) ** 2 + _HALF_LOG_2PI
    weight = valid.to(nll.dtype)
    return (nll * weight).sum() / weight.sum().clamp_min(1.0)


class MixtureSigmaNLL(nn.Module):
    r"""Module form of :func:`mixture_sigma_nll`.

    The sigmas given at construction can be overridden per call, which is how the
    :class:`~kstereo.losses.SigmaSchedule` drives them during training.

    Args:
        sigma_in: inlier standard error (px).
        sigma_out: outlier standard error (px).
        max_residual: optional clip of the residual (see :func:`mixture_sigma_nll`).

    Shape:
        - Input: prediction, p_out, target (and optional mask) :math:`(B, 1, H, W)`
        - Output: scalar

    Example:
        >>> loss = MixtureSigmaNLL(sigma_in=0.3, sigma_out=6.0)
        >>> x = torch.zeros(2, 1, 4, 4)
        >>> bool(loss(x, torch.full_like(x, 1.0), x + 3) < loss(x, torch.zeros_like(x), x + 3))
        True
    """

    def __init__(self, sigma_in: float, sigma_out: float, max_residual: float | None = None) -> None:
        super().__init__()
        check_finite_number(sigma_in, "sigma_in", minimum=0.0, strict=True)
        check_finite_number(sigma_out, "sigma_out", minimum=0.0, strict=True)
        if max_residual is not None:
            check_finite_number(max_residual, "max_residual", minimum=0.0, strict=True)
        self.sigma_in, self.sigma_out = float(sigma_in), float(sigma_out)
        self.max_residual = max_residual

    def forward(
        self,
        prediction: torch.Tensor,
        p_out: torch.Tensor,
        target: torch.Tensor,
        mask: torch.Tensor | None = None,
        sigma_in: float | None = None,
        sigma_out: float | None = None,
    ) -> torch.Tensor:
        return mixture_sigma_nll(
            prediction,
            p_out,
            target,
            self.sigma_in if sigma_in is None else sigma_in,
            self.sigma_out if sigma_out is None else sigma_out,
            mask,
            self.max_residual,
        )

    def extra_repr(self) -> str:
        return f"sigma_in={self.sigma_in}, sigma_out={self.sigma_out}"
