"""Separable 5x5 outlier head: 1x1 (25 -> 1), then 1x5, then 5x1, then a sigmoid."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from kstereo.core.checks import check_finite_number, check_float_tensor, check_odd, check_shape

__all__ = ["SeparableOutlierHead"]


class SeparableOutlierHead(nn.Module):
    r"""Outlier probability from features, with a 5x5 receptive field in 35 weights.

    The paper widens the last layer of the outlier branch to 5x5 so that pixels at the
    border between inliers and outliers do not tip the classifier into flagging everything;
    the separable form costs ``in_channels + 2 * kernel_size`` weights instead of
    ``in_channels * kernel_size ** 2`` (35 instead of 625 for 25 channels).

    Args:
        in_channels: feature channels (25 in the reference model).
        kernel_size: odd size of the spatial filter (5).
        return_logits: return the pre-sigmoid logit instead of :math:`p_{out}`.
        initial_p_out: :math:`p_{out}` of the untrained head (its bias is the logit of it).
            Starting near 0 means starting from "every pixel is an inlier", as the adaptive
            training scheme intends. Measured: a head starting at 0.5 under the inlier reward
            drives its logits down through the shared layers in the first steps, and the
            regression then learnt nothing for hundreds of steps (correlation of delta with
            the true residual 0.0 after 100 steps, against 0.36 when starting at 0.02).
        calibration: ``(scale, shift)`` of a Platt map on the logit, ``scale * z + shift``,
            fitted after training (:func:`kstereo.training.calibration.fit_p_out_calibration`)
            so that :math:`p_{out}` reads as the probability of an outlier; ``(1, 0)`` is none.
            A setting, not a weight: it travels with the model's keyword arguments.

    Shape:
        - Input: :math:`(B, C_{in}, H, W)`
        - Output: :math:`(B, 1, H, W)`, in ``[0, 1]`` unless ``return_logits``

    Example:
        >>> head = SeparableOutlierHead(25)
        >>> sum(p.numel() for n, p in head.named_parameters() if "weight" in n)
        35
        >>> head(torch.rand(2, 25, 7, 9)).shape
        torch.Size([2, 1, 7, 9])
    """

    def __init__(
        self,
        in_channels: int = 25,
        kernel_size: int = 5,
        return_logits: bool = False,
        initial_p_out: float = 0.02,
        calibration: tuple[float, float] = (1.0, 0.0),
    ) -> None:
        super().__init__()
        if len(calibration) != 2:
            raise ValueError(f"calibration must be (scale, shift), got {calibration!r}")
        check_finite_number(calibration[0], "calibration scale", minimum=0.0, strict=True)
        check_finite_number(calibration[1], "calibration shift")
        self.calibration = (float(calibration[0]), float(calibration[1]))
        check_finite_number(in_channels, "in_channels", minimum=1, integer=True)
        check_finite_number(initial_p_out, "initial_p_out", minimum=0.0, strict=True)
        if initial_p_out >= 1.0:
            raise ValueError(f"initial_p_out must be in (0, 1), got {initial_p_out}")
        check_odd(kernel_size, "kernel_size")
        pad = kernel_size // 2
        self.in_channels = in_channels
        self.return_logits = return_logits
        self.reduce = nn.Conv2d(in_channels, 1, 1)
        self.horizontal = nn.Conv2d(1, 1, (1, kernel_size), padding=(0, pad), bias=False)
        self.vertical = nn.Conv2d(1, 1, (kernel_size, 1), padding=(pad, 0), bias=False)
        # Start as a 1x1 head (centre taps 1) so early training sees per-pixel evidence.
        with torch.no_grad():
            self.horizontal.weight.zero_()[..., pad] = 1.0
            self.vertical.weight.zero_()[..., pad, :] = 1.0
            self.reduce.bias.fill_(math.log(initial_p_out / (1.0 - initial_p_out)))

    def spatial_filter(self, logits: torch.Tensor) -> torch.Tensor:
        """The 1xk then kx1 filters (zero padding) on the one-channel map after :attr:`reduce`."""
        return _line_filter(
            _line_filter(logits, self.horizontal.weight.flatten(), -1), self.vertical.weight.flatten(), -2
        )

    def calibrate(self, logits: torch.Tensor) -> torch.Tensor:
        """The Platt map ``scale * z + shift`` of :attr:`calibration` (identity by default)."""
        scale, shift = self.calibration
        return logits if (scale, shift) == (1.0, 0.0) else logits * scale + shift

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        """The calibrated logit, whatever :attr:`return_logits` says."""
        check_shape(x, "features", ["B", str(self.in_channels), "H", "W"])
        check_float_tensor(x, "features")
        return self.calibrate(self.spatial_filter(self.reduce(x)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        logits = self.logits(x)
        return logits if self.return_logits else torch.sigmoid(logits)

    def extra_repr(self) -> str:
        return f"in_channels={self.in_channels}, calibration={self.calibration}"


def _line_filter(x: torch.Tensor, taps: torch.Tensor, dim: int) -> torch.Tensor:
    """One-channel 1-D correlation along ``dim`` with zero padding, as shifted multiply-adds:
    the same result as the 1x5 / 5x1 convolution, without a convolution's per-call overhead,
    which rules a CPU's time for one channel."""
    pad = taps.numel() // 2
    size = x.shape[dim]
    padded = F.pad(x, (pad, pad, 0, 0) if dim == -1 else (0, 0, pad, pad))
    out = padded.narrow(dim, 0, size) * taps[0]
    for i in range(1, taps.numel()):
        out = out.addcmul(padded.narrow(dim, i, size), taps[i])
    return out
