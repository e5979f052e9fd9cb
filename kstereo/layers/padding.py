"""Edge (replicate) padding built from slices and ``torch.cat``.

``F.pad(mode="replicate")`` and ``nn.Conv2d(padding_mode="replicate")`` give the same values,
but their backward, ``replication_pad2d_backward``, fails in a compiled training step
(``torch.compile`` with Inductor, torch 2.13: a stride assertion in the op's fake kernel).
Here the border columns and rows are expanded copies of the edge, so the forward is the same
tensor bit for bit and the backward is a plain sum that every backend compiles.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from kstereo.core.checks import check_finite_number, check_shape

__all__ = ["ReplicateConv2d", "ReplicatePad2d", "replicate_pad2d"]


def _as_padding(padding: int | Sequence[int]) -> tuple[int, int, int, int]:
    """``(left, right, top, bottom)`` from one int or an ``F.pad``-style 4-sequence."""
    if isinstance(padding, int) and not isinstance(padding, bool):
        sides = (padding,) * 4
    elif isinstance(padding, Sequence) and len(padding) == 4:
        sides = tuple(padding)
    else:
        raise ValueError(f"padding must be an int or (left, right, top, bottom), got {padding!r}")
    for side in sides:
        check_finite_number(side, "each padding size", minimum=0, integer=True)
    return sides


def _pad_dim(x: torch.Tensor, dim: int, before: int, after: int) -> torch.Tensor:
    """``x`` with its first/last slice along ``dim`` repeated ``before``/``after`` times."""
    if before == after == 0:
        return x
    parts = [x]
    if before:
        parts.insert(0, x.narrow(dim, 0, 1).expand(*x.shape[:dim], before, *x.shape[dim:][1:]))
    if after:
        parts.append(x.narrow(dim, x.shape[dim] - 1, 1).expand(*x.shape[:dim], after, *x.shape[dim:][1:]))
    return torch.cat(parts, dim)


def replicate_pad2d(x: torch.Tensor, padding: int | Sequence[int]) -> torch.Tensor:
    r"""Pad the last two dimensions by repeating the edge pixels: ``F.pad(x, padding, "replicate")``.

    The output equals ``F.pad(..., mode="replicate")`` bit for bit; the backward avoids
    ``replication_pad2d_backward``, which breaks compiled training.

    Args:
        x: the tensor to pad.
        padding: one size for all four sides, or ``(left, right, top, bottom)`` as in ``F.pad``;
            sizes are integers ``>= 0`` and may exceed the image.

    Shape:
        - Input: :math:`(B, C, H, W)`
        - Output: :math:`(B, C, H + top + bottom, W + left + right)`

    Example:
        >>> replicate_pad2d(torch.tensor([[[[1.0, 2.0]]]]), (2, 1, 1, 0)).tolist()
        [[[[1.0, 1.0, 1.0, 2.0, 2.0], [1.0, 1.0, 1.0, 2.0, 2.0]]]]
    """
    check_shape(x, "x", ["B", "C", "H", "W"])
    left, right, top, bottom = _as_padding(padding)
    if (left or right) and x.shape[-1] == 0 or (top or bottom) and x.shape[-2] == 0:
        raise ValueError(f"cannot replicate the edge of an empty image, got shape {tuple(x.shape)}")
    return _pad_dim(_pad_dim(x, -1, left, right), -2, top, bottom)


class ReplicatePad2d(nn.Module):
    r"""Module form of :func:`replicate_pad2d`; a drop-in for ``nn.ReplicationPad2d``.

    Args:
        padding: one size for all sides, or ``(left, right, top, bottom)``.

    Shape:
        - Input: :math:`(B, C, H, W)`
        - Output: :math:`(B, C, H + top + bottom, W + left + right)`

    Example:
        >>> ReplicatePad2d(1)(torch.rand(2, 3, 4, 5)).shape
        torch.Size([2, 3, 6, 7])
    """

    def __init__(self, padding: int | Sequence[int]) -> None:
        super().__init__()
        self.padding = _as_padding(padding)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return replicate_pad2d(x, self.padding)

    def extra_repr(self) -> str:
        return f"padding={self.padding}"


class ReplicateConv2d(nn.Conv2d):
    """``nn.Conv2d(kernel_size, padding=kernel_size // 2, padding_mode="replicate")`` padded
    by :func:`replicate_pad2d`: the same output and state dict, and a compiled backward that
    does not go through ``replication_pad2d_backward``.

    Args:
        in_channels, out_channels: as ``nn.Conv2d``.
        kernel_size: odd side of the square kernel ("same" output size).

    Shape:
        - Input: :math:`(B, C_{in}, H, W)`
        - Output: :math:`(B, C_{out}, H, W)`

    Example:
        >>> conv = ReplicateConv2d(3, 4, 3)
        >>> plain = nn.Conv2d(3, 4, 3, padding=1, padding_mode="replicate")
        >>> _ = plain.load_state_dict(conv.state_dict())
        >>> x = torch.rand(1, 3, 5, 6)
        >>> torch.equal(conv(x), plain(x))
        True
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int) -> None:
        super().__init__(in_channels, out_channels, kernel_size, padding=kernel_size // 2, padding_mode="replicate")

    def _conv_forward(self, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        x = replicate_pad2d(x, self._reversed_padding_repeated_twice)
        return F.conv2d(x, weight, bias, self.stride, 0, self.dilation, self.groups)
