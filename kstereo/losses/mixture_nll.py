"""Gaussian negative log-likelihood with an inlier/outlier mixture of standard errors (eq. 6)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from kstereo.core.checks import check_finite_number, check_float_tensor, check_shape

__all__ = ["MixtureSigmaNLL", "mixture_log_sigma", "mixture_sigma", "mixture_sigma_nll"]

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_TAILS = ("clip", "linear")


def mixture_sigma(p_out: torch.Tensor, sigma_in: float, sigma_out: float) -> torch.Tensor:
    r""":math:`\sigma = \sigma_{in} + (\sigma_{out} - \sigma_{in}) p_{out}`.

    Example:
        >>> mixture_sigma(torch.tensor([0.0, 0.5, 1.0]), 0.25, 4.25).tolist()
        [0.25, 2.25, 4.25]
    """
    return sigma_in + (sigma_out - sigma_in) * p_out


def mixture_log_sigma(logits: torch.Tensor, sigma_in: float, sigma_out: float) -> torch.Tensor:
    r""":math:`\log \sigma` of :func:`mixture_sigma` from the outlier logit :math:`z`, in log space.

    .. math::
        \log \sigma = \operatorname{logaddexp}\big(\log \sigma_{in} + \log s(-z),\;
                                                 \log \sigma_{out} + \log s(z)\big)

    with :math:`s` the sigmoid. Unlike ``log(mixture_sigma(sigmoid(z)))`` it keeps a gradient
    when :math:`s(z)` rounds to 0 or 1 (from :math:`|z| \approx 17` in float32).

    Example:
        >>> mixture_log_sigma(torch.tensor([-30.0, 0.0, 30.0]), 0.25, 4.25).exp().tolist()
        [0.25, 2.25, 4.25]
    """
    return torch.logaddexp(F.logsigmoid(-logits) + math.log(sigma_in), F.logsigmoid(logits) + math.log(sigma_out))


def _check_nll_inputs(prediction, p_out, target, sigma_in, sigma_out, mask, max_residual, residual_tail) -> None:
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
    if mask is not None and mask.shape != target.shape:
        raise ValueError(f"mask must have shape {tuple(target.shape)}, got {tuple(mask.shape)}")
    if max_residual is not None:
        check_finite_number(max_residual, "max_residual", minimum=0.0, strict=True)
    _check_tail(residual_tail, max_residual)


def _check_tail(residual_tail: str, max_residual: float | None) -> None:
    if residual_tail not in _TAILS:
        raise ValueError(f'residual_tail must be "clip" or "linear", got {residual_tail!r}')
    if residual_tail == "linear" and max_residual is None:
        raise ValueError('residual_tail="linear" needs a max_residual: the residual where the tail starts')


def mixture_sigma_nll(
    prediction: torch.Tensor,
    p_out: torch.Tensor,
    target: torch.Tensor,
    sigma_in: float,
    sigma_out: float,
    mask: torch.Tensor | None = None,
    max_residual: float | None = None,
    *,
    from_logits: bool = False,
    residual_tail: str = "clip",
) -> torch.Tensor:
    r"""Mean NLL of ``target`` under :math:`\mathcal{N}(\text{prediction}, \sigma^2)`, eq. 6.

    .. math::
        \ell = \log \sigma + \frac{(d - \hat d)^2}{2 \sigma^2} + \tfrac{1}{2}\log 2\pi,
        \quad \sigma = \sigma_{in} + (\sigma_{out} - \sigma_{in})\, p_{out}

    averaged over pixels whose ground truth is valid: ``mask`` true and ``target`` finite.
    With no valid pixel the result is 0 (and its gradient too), not NaN.

    Args:
        prediction: refined disparity :math:`d_{raw} + \delta`.
        p_out: outlier probability in ``[0, 1]``, or its logit with ``from_logits``.
        target: ground-truth disparity; ``inf``/``nan`` mark missing values.
        sigma_in: inlier standard error (px).
        sigma_out: outlier standard error (px).
        mask: optional bool/float mask of pixels to use.
        max_residual: clip ``|target - prediction|`` at this value (px). Errors beyond it
            (a wrong integer match tens of pixels off) then pull only on ``p_out``, never on
            the regression, which could not correct them anyway. ``None`` is eq. 6 as printed.
        from_logits: ``p_out`` holds logits (e.g. ``SeparableOutlierHead(return_logits=True)``);
            :math:`\log\sigma` is then taken in log space (:func:`mixture_log_sigma`), which
            stays finite and keeps its gradient at logits of :math:`\pm 30` and beyond.
        residual_tail: past ``max_residual``, ``"clip"`` (no gradient on the prediction, the
            default and the behaviour before this option) or ``"linear"``: the quadratic term
            continues as :math:`(m |r| - m^2 / 2) / \sigma^2` (Huber), so a gross error still
            pulls the prediction with the constant force :math:`m / \sigma^2`.

    Shape:
        - prediction, p_out, target, mask: :math:`(B, 1, H, W)`
        - Output: scalar

    Example:
        >>> pred = torch.zeros(1, 1, 2, 2)
        >>> round(float(mixture_sigma_nll(pred, torch.zeros_like(pred), pred, 1.0, 5.0)), 4)
        0.9189
        >>> logits = torch.full_like(pred, -30.0)   # p_out = 1e-13: sigma = sigma_in
        >>> round(float(mixture_sigma_nll(pred, logits, pred, 1.0, 5.0, from_logits=True)), 4)
        0.9189
    """
    _check_nll_inputs(prediction, p_out, target, sigma_in, sigma_out, mask, max_residual, residual_tail)
    valid = torch.isfinite(target)
    if mask is not None:
        valid = valid & (mask > 0)
    if from_logits:
        log_sigma = mixture_log_sigma(p_out, sigma_in, sigma_out)
        sigma = log_sigma.exp()
    else:
        sigma = mixture_sigma(p_out, sigma_in, sigma_out)
        log_sigma = torch.log(sigma)
    residual = torch.where(valid, target - prediction, torch.zeros_like(prediction))
    nll = log_sigma + 0.5 * (_clip(residual, max_residual) / sigma) ** 2 + _HALF_LOG_2PI
    if residual_tail == "linear":
        clipped = _clip(residual, max_residual)
        nll = nll + max_residual * (residual.abs() - clipped.abs()) / sigma**2
    weight = valid.to(nll.dtype)
    return (nll * weight).sum() / weight.sum().clamp_min(1.0)


def _clip(residual: torch.Tensor, max_residual: float | None) -> torch.Tensor:
    return residual if max_residual is None else residual.clamp(-max_residual, max_residual)


class MixtureSigmaNLL(nn.Module):
    r"""Module form of :func:`mixture_sigma_nll`.

    The sigmas given at construction can be overridden per call, which is how the
    :class:`~kstereo.losses.SigmaSchedule` drives them during training.

    Args:
        sigma_in: inlier standard error (px).
        sigma_out: outlier standard error (px).
        max_residual: optional clip of the residual (see :func:`mixture_sigma_nll`).
        from_logits: the second input is the outlier logit, not :math:`p_{out}`.
        residual_tail: ``"clip"`` or ``"linear"`` past ``max_residual``.

    Shape:
        - Input: prediction, p_out (or logits), target (and optional mask) :math:`(B, 1, H, W)`
        - Output: scalar

    Example:
        >>> loss = MixtureSigmaNLL(sigma_in=0.3, sigma_out=6.0)
        >>> x = torch.zeros(2, 1, 4, 4)
        >>> bool(loss(x, torch.full_like(x, 1.0), x + 3) < loss(x, torch.zeros_like(x), x + 3))
        True
        >>> robust = MixtureSigmaNLL(0.3, 6.0, max_residual=4.0, from_logits=True, residual_tail="linear")
        >>> prediction = torch.zeros(1, 1, 1, 1, requires_grad=True)
        >>> robust(prediction, torch.zeros_like(x[:1, :, :1, :1]), torch.full((1, 1, 1, 1), 40.0)).backward()
        >>> bool(prediction.grad < 0)   # a gross error still pulls the prediction
        True
    """

    def __init__(
        self,
        sigma_in: float,
        sigma_out: float,
        max_residual: float | None = None,
        *,
        from_logits: bool = False,
        residual_tail: str = "clip",
    ) -> None:
        super().__init__()
        check_finite_number(sigma_in, "sigma_in", minimum=0.0, strict=True)
        check_finite_number(sigma_out, "sigma_out", minimum=0.0, strict=True)
        if max_residual is not None:
            check_finite_number(max_residual, "max_residual", minimum=0.0, strict=True)
        _check_tail(residual_tail, max_residual)
        self.sigma_in, self.sigma_out = float(sigma_in), float(sigma_out)
        self.max_residual = max_residual
        self.from_logits, self.residual_tail = bool(from_logits), residual_tail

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
            from_logits=self.from_logits,
            residual_tail=self.residual_tail,
        )

    def extra_repr(self) -> str:
        extra = f"sigma_in={self.sigma_in}, sigma_out={self.sigma_out}"
        if self.max_residual is not None:
            extra += f", max_residual={self.max_residual}, residual_tail={self.residual_tail!r}"
        return extra + (", from_logits=True" if self.from_logits else "")
