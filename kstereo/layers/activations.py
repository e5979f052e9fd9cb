"""Leaky-Hardswish activation (Section 3.2.2 of the paper)."""

from __future__ import annotations

import torch
from torch import nn

from kstereo.core.checks import check_finite_number, check_float_tensor

__all__ = ["LeakyHardswish", "leaky_hardswish"]


def _check_negative_slope(negative_slope: object) -> None:
    """The one check of the leak, shared by the function and the module (finite, ``>= 0``)."""
    check_finite_number(negative_slope, "negative_slope", minimum=0.0)


def leaky_hardswish(x: torch.Tensor, negative_slope: float = 0.1) -> torch.Tensor:
    r"""Leaky-Hardswish: :math:`f(x) = x \cdot \max(0, \min(1, (x + 1) / 2)) + \lambda x`.

    Unlike MobileNetV3's Hardswish (``(x + 3) / 6``) the gate spans ``[-1, 1]``, and the leak
    ``lambda`` keeps the derivative non-zero everywhere but at two points.

    Args:
        x: any tensor.
        negative_slope: the leak :math:`\lambda`, a finite number ``>= 0``.

    Raises:
        TypeError: if ``x`` is not floating point or ``negative_slope`` is not a number.
        ValueError: if ``negative_slope`` is NaN, infinite or negative.

    Shape:
        - Input: :math:`(*)`
        - Output: :math:`(*)`, same shape

    Example:
        >>> leaky_hardswish(torch.tensor([-2.0, 0.0, 0.5, 2.0]), 0.1)
        tensor([-0.2000,  0.0000,  0.4250,  2.2000])
    """
    check_float_tensor(x, "x")
    _check_negative_slope(negative_slope)
    gate = ((x + 1.0) * 0.5).clamp(0.0, 1.0)
    return x * gate + negative_slope * x


class LeakyHardswish(nn.Module):
    r"""Module form of :func:`leaky_hardswish`.

    Args:
        negative_slope: the leak :math:`\lambda` (default 0.1).

    Shape:
        - Input: :math:`(*)`
        - Output: :math:`(*)`

    Example:
        >>> LeakyHardswish(0.1)(torch.zeros(2, 3)).shape
        torch.Size([2, 3])
    """

    def __init__(self, negative_slope: float = 0.1) -> None:
        super().__init__()
        _check_negative_slope(negative_slope)
        self.negative_slope = float(negative_slope)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return leaky_hardswish(x, self.negative_slope)

    def extra_repr(self) -> str:
        return f"negative_slope={self.negative_slope}"
