"""Bayes-by-backprop 1x1 convolution with the local reparameterisation trick."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from kstereo.core.checks import check_finite_number, check_float_tensor, check_shape

__all__ = ["VariationalConv1x1", "gaussian_kl"]


def gaussian_kl(mean: torch.Tensor, std: torch.Tensor, prior_std: float = 1.0) -> torch.Tensor:
    r"""Closed-form :math:`KL(\mathcal{N}(\mu, \sigma^2) \,\|\, \mathcal{N}(0, \sigma_p^2))`, summed.

    .. math::
        \sum \log\frac{\sigma_p}{\sigma} + \frac{\sigma^2 + \mu^2}{2\sigma_p^2} - \frac{1}{2}

    Example:
        >>> float(gaussian_kl(torch.zeros(3), torch.ones(3), 1.0))
        0.0
    """
    check_finite_number(prior_std, "prior_std", minimum=0.0, strict=True)
    var_ratio = (std / prior_std) ** 2
    return 0.5 * (var_ratio + (mean / prior_std) ** 2 - 1.0 - torch.log(var_ratio)).sum()


class VariationalConv1x1(nn.Module):
    r"""1x1 convolution whose weights are Gaussian: a mean and a softplus scale each.

    In ``"sample"`` mode every output pixel gets its own weight sample through the local
    reparameterisation trick: a 1x1 convolution is a per-pixel linear map, so its output is
    Gaussian with mean :math:`\mu_W x + \mu_b` and variance :math:`\sigma_W^2 x^2 + \sigma_b^2`
    and can be sampled directly, which is cheaper and has lower variance than sampling the
    weights. In ``"mean"`` mode it is an ordinary convolution with the mean weights, the
    single-pass prediction of the paper. By default it samples while training and uses the
    mean in eval mode; :attr:`mode` overrides that.

    Args:
        in_channels: input channels.
        out_channels: output channels.
        bias: learn a Gaussian bias too.
        prior_std: :math:`\sigma_\theta` of the zero-mean Gaussian prior (1 in the paper).
        init_std: initial weight standard deviation.

    Shape:
        - Input: :math:`(B, C_{in}, H, W)`
        - Output: :math:`(B, C_{out}, H, W)`

    Example:
        >>> layer = VariationalConv1x1(4, 2).eval()
        >>> x = torch.rand(1, 4, 3, 3)
        >>> torch.allclose(layer(x), layer(x))   # mean mode is deterministic
        True
        >>> float(layer.kl().detach()) > 0
        True
    """

    def __init__(
        self, in_channels: int, out_channels: int, bias: bool = True, prior_std: float = 1.0, init_std: float = 1e-3
    ) -> None:
        super().__init__()
        check_finite_number(in_channels, "in_channels", minimum=1, integer=True)
        check_finite_number(out_channels, "out_channels", minimum=1, integer=True)
        check_finite_number(prior_std, "prior_std", minimum=0.0, strict=True)
        check_finite_number(init_std, "init_std", minimum=0.0, strict=True)
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.prior_std = float(prior_std)
        self.mode: str | None = None
        bound = 1.0 / math.sqrt(in_channels)
        rho0 = math.log(math.expm1(init_std))  # softplus^-1
        self.weight_mu = nn.Parameter(torch.empty(out_channels, in_channels, 1, 1).uniform_(-bound, bound))
        self.weight_rho = nn.Parameter(torch.full((out_channels, in_channels, 1, 1), rho0))
        if bias:
            self.bias_mu = nn.Parameter(torch.zeros(out_channels))
            self.bias_rho = nn.Parameter(torch.full((out_channels,), rho0))
        else:
            self.register_parameter("bias_mu", None)
            self.register_parameter("bias_rho", None)

    @property
    def sampling(self) -> bool:
        """Whether the next forward samples (``mode`` set, else training)."""
        if self.mode is None:
            return self.training
        if self.mode not in ("sample", "mean"):
            raise ValueError(f"mode must be 'sample', 'mean' or None, got {self.mode!r}")
        return self.mode == "sample"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        check_shape(x, "x", ["B", str(self.in_channels), "H", "W"])
        check_float_tensor(x, "x")
        mean = F.conv2d(x, self.weight_mu, self.bias_mu)
        if not self.sampling:
            return mean
        w_var = F.softplus(self.weight_rho) ** 2
        b_var = None if self.bias_rho is None else F.softplus(self.bias_rho) ** 2
        var = F.conv2d(x * x, w_var, b_var)
        return mean + var.clamp_min(1e-16).sqrt() * torch.randn_like(mean)

    def kl(self) -> torch.Tensor:
        """KL divergence of the weight posterior from the prior, summed over all weights."""
        total = gaussian_kl(self.weight_mu, F.softplus(self.weight_rho), self.prior_std)
        if self.bias_mu is not None:
            total = total + gaussian_kl(self.bias_mu, F.softplus(self.bias_rho), self.prior_std)
        return total

    def extra_repr(self) -> str:
        return f"{self.in_channels}, {self.out_channels}, prior_std={self.prior_std}"
