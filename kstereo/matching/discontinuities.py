"""Pixels near a discontinuity of the raw disparity, where window fattening puts its errors.

At a depth edge the foreground's texture dominates the windows of the background pixels
beside it, so they take the foreground's disparity: the raw map's step lands up to half a
window away from the true edge, on the wrong side. The errors are consistent in both views and
come with a strong ZNCC peak, so neither a left-right check nor the refiner's ``p_out``
reliably sees them (on Motorcycle, 86% of the gross errors ``p_out`` validates lie within 2 px
of a depth edge). Leaving the pixels within ``window // 2`` of a raw step out of the
semi-dense map removes most of them, at a known cost in density.

The screens that decide the semi-dense map from these masks and ``p_out`` live with the
selection stage (:mod:`kstereo.inference.selection`).

The frame's edge is a step too: within ``window // 2`` of it the window hangs over the image's
border (the matcher pads it) and the full-search check has no full window to judge by, so
:func:`~kstereo.inference.selection.screen_p_out` leaves those pixels out with the same margin.
On 6 validation scenes of each render profile (640x480, the shipped refiner) the validated pixels there were off by more
than 1 px 4 to 40 times as often as the others (``active`` 0.19% against 0.01%, the training
mixture 5.8% against 0.38%), with a 1.5 to 5 times higher MAE; they are 1.9% of the evaluable
pixels.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from kstereo.core.box import dilate_mask
from kstereo.core.checks import check_finite_number, check_float_tensor, check_shape

__all__ = ["NearDiscontinuity", "dilate_mask", "discontinuity_margin", "near_discontinuity", "near_frame_edge"]


def discontinuity_margin(margin: int | None, window: int) -> int:
    """The margin to use: ``window // 2`` (how far a window's fattening reaches) for ``None``.

    Example:
        >>> discontinuity_margin(None, 7), discontinuity_margin(0, 7)
        (3, 0)
    """
    margin = window // 2 if margin is None else margin
    check_finite_number(margin, "discontinuity_margin", minimum=0, integer=True)
    return margin


def near_discontinuity(
    disparity: torch.Tensor, margin: int, jump: float = 1.0, low_side_margin: int | None = None
) -> torch.Tensor:
    """``True`` within ``margin`` px (Chebyshev) of a step larger than ``jump`` in ``disparity``.

    Both pixels of a step count as on it; ``margin=0`` flags those alone.

    Window fattening errs on one side of a step only: a background pixel beside a depth edge
    takes the foreground's larger disparity, so the raw step lands inside the background and the
    wrong pixels lie on its high-disparity side. With ``low_side_margin`` a pixel that has a
    disparity higher than its own by more than ``jump`` within ``margin + 1`` px (it lies on a
    step's low side) is flagged only within ``low_side_margin`` px of the step; the high side keeps
    ``margin``.

    Args:
        disparity: a raw disparity map.
        margin: reach around each step, px.
        jump: the smallest step between neighbours (px) that counts as a discontinuity.
        low_side_margin: reach on a step's low-disparity side, at most ``margin``; ``None``:
            ``margin`` on both sides.

    Shape:
        - Input: :math:`(B, 1, H, W)`
        - Output: :math:`(B, 1, H, W)`, bool

    Example:
        >>> d = torch.tensor([[[[5.0, 5, 5, 5, 9, 9, 9, 9]]]])
        >>> near_discontinuity(d, 1)[0, 0, 0].int().tolist()
        [0, 0, 1, 1, 1, 1, 0, 0]
        >>> near_discontinuity(d, 1, jump=4.0).any().item()  # a 4 px step is not larger than 4
        False
        >>> near_discontinuity(d, 2, low_side_margin=0)[0, 0, 0].int().tolist()  # 5 is the low side
        [0, 0, 0, 1, 1, 1, 1, 0]
    """
    check_shape(disparity, "disparity", ["B", "1", "H", "W"])
    check_float_tensor(disparity, "disparity")
    check_finite_number(margin, "margin", minimum=0, integer=True)
    check_finite_number(jump, "jump", minimum=0.0)
    if low_side_margin is not None:
        check_finite_number(low_side_margin, "low_side_margin", minimum=0, integer=True)
        if low_side_margin > margin:
            raise ValueError(f"low_side_margin ({low_side_margin}) must be at most margin ({margin})")
    steps_x = (disparity[..., :, 1:] - disparity[..., :, :-1]).abs() > jump
    steps_y = (disparity[..., 1:, :] - disparity[..., :-1, :]).abs() > jump
    on_step = (
        F.pad(steps_x, (1, 0)) | F.pad(steps_x, (0, 1)) | F.pad(steps_y, (0, 0, 1, 0)) | F.pad(steps_y, (0, 0, 0, 1))
    )
    near = dilate_mask(on_step, margin) if margin else on_step
    if low_side_margin is None or low_side_margin == margin:
        return near
    # the step's high pixel lies one px past its low one: look margin + 1 px far
    low_side = _local_max(disparity, margin + 1) - disparity > jump
    return (near & ~low_side) | (dilate_mask(on_step, low_side_margin) if low_side_margin else on_step)


def _local_max(x: torch.Tensor, margin: int) -> torch.Tensor:
    """The maximum over each ``2 margin + 1`` square inside the frame, as shifted maxima along
    the rows then the columns: a few passes over the map, far cheaper on a CPU than a float max
    pooling (the same values: a maximum is exact)."""
    out = x
    for dim in (-1, -2):
        source, out = out, out.clone()
        size = out.shape[dim]
        for k in range(1, min(margin, size - 1) + 1):
            ahead, behind = out.narrow(dim, 0, size - k), out.narrow(dim, k, size - k)
            torch.maximum(ahead, source.narrow(dim, k, size - k), out=ahead)
            torch.maximum(behind, source.narrow(dim, 0, size - k), out=behind)
    return out


def near_frame_edge(like: torch.Tensor, margin: int) -> torch.Tensor:
    """``True`` within ``margin`` px of the frame's edge, in ``like``'s shape (B, 1, H, W)."""
    height, width = like.shape[-2:]
    rows = torch.arange(height, device=like.device)
    cols = torch.arange(width, device=like.device)
    inside_rows = (rows >= margin) & (rows < height - margin)
    inside_cols = (cols >= margin) & (cols < width - margin)
    return ~(inside_rows[:, None] & inside_cols[None, :]).expand_as(like)


class NearDiscontinuity(nn.Module):
    """Module form of :func:`near_discontinuity`.

    Args:
        margin: reach around each step, px (``window // 2`` of the matcher: how far window
            fattening reaches).
        jump: the smallest step (px) that counts.
        low_side_margin: reach on a step's low-disparity side (:func:`near_discontinuity`).

    Shape:
        - Input: :math:`(B, 1, H, W)`
        - Output: :math:`(B, 1, H, W)`, bool

    Example:
        >>> NearDiscontinuity(3)(torch.zeros(2, 1, 8, 8)).any().item()
        False
    """

    def __init__(self, margin: int, jump: float = 1.0, low_side_margin: int | None = None) -> None:
        super().__init__()
        check_finite_number(margin, "margin", minimum=0, integer=True)
        check_finite_number(jump, "jump", minimum=0.0)
        self.margin, self.jump, self.low_side_margin = margin, float(jump), low_side_margin
        near_discontinuity(torch.zeros(1, 1, 1, 1), margin, jump, low_side_margin)  # the settings' checks

    def forward(self, disparity: torch.Tensor) -> torch.Tensor:
        return near_discontinuity(disparity, self.margin, self.jump, self.low_side_margin)

    def extra_repr(self) -> str:
        return f"margin={self.margin}, jump={self.jump}, low_side_margin={self.low_side_margin}"
