"""Window sums by shifted slices: ``2 (w - 1)`` additions a pixel, on any device.

On a CPU, ``F.avg_pool2d`` with a stride of 1 loops over every tap of every window, and its
separable ``(w, 1)`` / ``(1, w)`` form does not vectorise across a row (the two compared:
``docs/results/implementation_timings.md``). Each pass adds whole shifted slices, so the work
vectorises and autograd and ``torch.compile`` see plain additions.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from kstereo.core.checks import check_finite_number, check_float_tensor

__all__ = ["box_mean", "box_sum", "dilate_mask", "replicate_interior"]


def box_sum(x: torch.Tensor, window: int) -> torch.Tensor:
    r"""Sum of every full ``window x window`` neighbourhood (no padding: 'valid').

    Args:
        x: the input; its last two dimensions are the image.
        window: the side of the square window, at most the image's height and width.

    Shape:
        - Input: :math:`(*, H, W)`
        - Output: :math:`(*, H - w + 1, W - w + 1)`

    Example:
        >>> box_sum(torch.arange(16.0).view(1, 1, 4, 4), 3)
        tensor([[[[45., 54.],
                  [81., 90.]]]])
    """
    check_float_tensor(x, "x")
    check_finite_number(window, "window", minimum=1, integer=True)
    if x.dim() < 2 or x.shape[-2] < window or x.shape[-1] < window:
        raise ValueError(
            f"a {window}x{window} window sum needs an image of at least {window}x{window}, got shape {tuple(x.shape)}"
        )
    height, width = x.shape[-2] - window + 1, x.shape[-1] - window + 1
    # in place on fresh copies: autograd tracks it (an addition's backward needs no values)
    rows = x[..., :, :width].clone()
    for i in range(1, window):
        rows.add_(x[..., :, i : i + width])
    out = rows[..., :height, :].clone()
    for i in range(1, window):
        out.add_(rows[..., i : i + height, :])
    return out


def box_mean(x: torch.Tensor, window: int) -> torch.Tensor:
    r"""Mean of every full ``window x window`` neighbourhood: :func:`box_sum` over ``window**2``.

    Args:
        x: the input; its last two dimensions are the image.
        window: the side of the square window, at most the image's height and width.

    Shape:
        - Input: :math:`(*, H, W)`
        - Output: :math:`(*, H - w + 1, W - w + 1)`

    Example:
        >>> box_mean(torch.ones(1, 3, 5), 3)
        tensor([[[1., 1., 1.]]])
    """
    return box_sum(x, window).div_(window * window)


def replicate_interior(t: torch.Tensor, half: int) -> torch.Tensor:
    r"""Pad a map of full windows only (e.g. :func:`box_mean`'s) back to full size by
    replicating its borders; a map with no full window gives zeros.

    Args:
        t: the interior map, :math:`(B, C, h, w)`.
        half: half the window side: ``half`` rows and columns are added on each side.

    Returns:
        :math:`(B, C, h + 2 \cdot half, w + 2 \cdot half)`; :math:`(B, 1, \ldots)` of zeros when
        ``h`` or ``w`` is 0.

    Example:
        >>> replicate_interior(box_mean(torch.arange(16.0).view(1, 1, 4, 4), 3), 1)[0, 0]
        tensor([[ 5.,  5.,  6.,  6.],
                [ 5.,  5.,  6.,  6.],
                [ 9.,  9., 10., 10.],
                [ 9.,  9., 10., 10.]])
    """
    if t.shape[-1] == 0 or t.shape[-2] == 0:  # no full window fits: one value for the frame
        return t.new_zeros(t.shape[0], 1, t.shape[-2] + 2 * half, t.shape[-1] + 2 * half)
    return F.pad(t, (half, half, half, half), mode="replicate")


def dilate_mask(mask: torch.Tensor, margin: int) -> torch.Tensor:
    """``mask`` grown by ``margin`` px in Chebyshev distance: a ``2 margin + 1`` square max,
    done as two 1D passes of ORs on bytes, far cheaper on a CPU than a float max pooling.

    Shape:
        - Input: :math:`(*, H, W)` bool
        - Output: :math:`(*, H, W)` bool

    Example:
        >>> mask = torch.zeros(1, 1, 5, 5, dtype=torch.bool)
        >>> mask[..., 2, 2] = True
        >>> dilate_mask(mask, 1).sum().item()
        9
    """
    out = mask
    for dim, pad in ((-1, (margin, margin, 0, 0)), (-2, (0, 0, margin, margin))):
        size = out.shape[dim]
        padded = F.pad(out.to(torch.uint8), pad)
        grown = padded.narrow(dim, 0, size).clone()
        for shift in range(1, 2 * margin + 1):
            grown |= padded.narrow(dim, shift, size)
        out = grown.bool()
    return out
