"""Pixels near a discontinuity of the raw disparity, where window fattening puts its errors.

At a depth edge the foreground's texture dominates the windows of the background pixels
beside it, so they take the foreground's disparity: the raw map's step lands up to half a
window away from the true edge, on the wrong side. The errors are consistent in both views and
come with a strong ZNCC peak, so neither a left-right check nor the refiner's ``p_out``
reliably sees them (on Motorcycle, 86% of the gross errors ``p_out`` validates lie within 2 px
of a depth edge). Leaving the pixels within ``window // 2`` of a raw step out of the
semi-dense map removes most of them, at a known cost in density.

A second screen covers ambiguous matches: where the coarsest level's full search found a rival
peak almost as high as the best (:func:`~kstereo.matching.cues.peak_margin`, the
``peak_margin`` cue), the coarse-to-fine search chose between periods of a repetitive texture
(stripes, checkerboards) or between noise peaks, and the finer levels only refine that choice.
Such a wrong period is consistent over a whole surface, with a strong peak at the finest level,
and the refiner validates it. :data:`MIN_PEAK_MARGIN` (0.2) is the smallest margin at which the
validated share off by more than 1 px stays within the 5% that ``p_out <= 0.05`` promises on
the validation scenes of every render profile (passive 30% to 4.9%, ambient 1.6% to 0.26%,
the training mixture 1.6% to 0.6%, for 1.8 points of density on ``active``).

The frame's edge is a step too: within ``window // 2`` of it the window hangs over the image's
border (the matcher pads it) and the full-search check has no full window to judge by, so
:func:`screen_p_out` leaves those pixels out with the same margin. On 6 validation scenes of
each render profile (640x480, the shipped refiner) the validated pixels there were off by more
than 1 px 4 to 40 times as often as the others (``active`` 0.19% against 0.01%, the training
mixture 5.8% against 0.38%), with a 1.5 to 5 times higher MAE; they are 1.9% of the evaluable
pixels.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from kstereo.core.checks import check_finite_number, check_float_tensor, check_shape

__all__ = [
    "FULL_SEARCH_REACH",
    "MIN_PEAK_MARGIN",
    "NearDiscontinuity",
    "check_screens",
    "discontinuity_margin",
    "near_discontinuity",
    "screen_p_out",
]

#: Pixels whose coarsest-level peak margin is below this are never validated (see above).
MIN_PEAK_MARGIN = 0.2

#: The pipeline's default reach of the full-search check's refusals (:func:`screen_p_out`): 0,
#: the refused pixels alone. ``window // 2`` (3 px) refuses their fattening reach too. On 4
#: validation scenes of each render profile (640x480, the shipped refiner) it took density from
#: 64.7% to 54.0% on ``active`` and 36.2% to 23.1% on ``sparse``, for gross shares that were
#: already below 0.4% (``passive`` 0.33% to 0%, the training mixture 0.19% to 0.06%), so it is
#: opt-in: for data far from the renders, where the fattening reaches the semi-dense map.
FULL_SEARCH_REACH = 0


def discontinuity_margin(margin: int | None, window: int) -> int:
    """The margin to use: ``window // 2`` (how far a window's fattening reaches) for ``None``.

    Example:
        >>> discontinuity_margin(None, 7), discontinuity_margin(0, 7)
        (3, 0)
    """
    margin = window // 2 if margin is None else margin
    check_finite_number(margin, "discontinuity_margin", minimum=0, integer=True)
    return margin


def near_discontinuity(disparity: torch.Tensor, margin: int, jump: float = 1.0) -> torch.Tensor:
    """``True`` within ``margin`` px (Chebyshev) of a step larger than ``jump`` in ``disparity``.

    Both pixels of a step count as on it; ``margin=0`` flags those alone.

    Args:
        disparity: a raw disparity map.
        margin: reach around each step, px.
        jump: the smallest step between neighbours (px) that counts as a discontinuity.

    Shape:
        - Input: :math:`(B, 1, H, W)`
        - Output: :math:`(B, 1, H, W)`, bool

    Example:
        >>> d = torch.tensor([[[[5.0, 5, 5, 5, 9, 9, 9, 9]]]])
        >>> near_discontinuity(d, 1)[0, 0, 0].int().tolist()
        [0, 0, 1, 1, 1, 1, 0, 0]
        >>> near_discontinuity(d, 1, jump=4.0).any().item()  # a 4 px step is not larger than 4
        False
    """
    check_shape(disparity, "disparity", ["B", "1", "H", "W"])
    check_float_tensor(disparity, "disparity")
    check_finite_number(margin, "margin", minimum=0, integer=True)
    check_finite_number(jump, "jump", minimum=0.0)
    steps_x = (disparity[..., :, 1:] - disparity[..., :, :-1]).abs() > jump
    steps_y = (disparity[..., 1:, :] - disparity[..., :-1, :]).abs() > jump
    on_step = (
        F.pad(steps_x, (1, 0)) | F.pad(steps_x, (0, 1)) | F.pad(steps_y, (0, 0, 1, 0)) | F.pad(steps_y, (0, 0, 0, 1))
    )
    return _dilate(on_step, margin) if margin else on_step


def _dilate(mask: torch.Tensor, margin: int) -> torch.Tensor:
    """``mask`` grown by ``margin`` px in Chebyshev distance: a ``2 margin + 1`` square max,
    done as two 1D passes of ORs on bytes (50x faster than a float max pooling on a CPU)."""
    out = mask
    for dim, pad in ((-1, (margin, margin, 0, 0)), (-2, (0, 0, margin, margin))):
        size = out.shape[dim]
        padded = F.pad(out.to(torch.uint8), pad)
        grown = padded.narrow(dim, 0, size).clone()
        for shift in range(1, 2 * margin + 1):
            grown |= padded.narrow(dim, shift, size)
        out = grown.bool()
    return out


def _near_frame_edge(like: torch.Tensor, margin: int) -> torch.Tensor:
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

    Shape:
        - Input: :math:`(B, 1, H, W)`
        - Output: :math:`(B, 1, H, W)`, bool

    Example:
        >>> NearDiscontinuity(3)(torch.zeros(2, 1, 8, 8)).any().item()
        False
    """

    def __init__(self, margin: int, jump: float = 1.0) -> None:
        super().__init__()
        check_finite_number(margin, "margin", minimum=0, integer=True)
        check_finite_number(jump, "jump", minimum=0.0)
        self.margin, self.jump = margin, float(jump)

    def forward(self, disparity: torch.Tensor) -> torch.Tensor:
        return near_discontinuity(disparity, self.margin, self.jump)

    def extra_repr(self) -> str:
        return f"margin={self.margin}, jump={self.jump}"


def check_screens(min_peak_margin: float, min_full_search_margin: float | None, full_search_reach: int) -> None:
    """Check the settings of :func:`screen_p_out`'s screens, as the pipeline and the evaluation
    take them: a peak margin of at least 0, a full-search margin in [-2, 2] (ZNCC differences) or
    ``None`` (no check), and a whole reach of at least 0 px that needs the check.

    Example:
        >>> check_screens(0.2, 0.0, 3)
        >>> check_screens(0.2, None, 3)
        Traceback (most recent call last):
        ...
        ValueError: full_search_reach > 0 needs the full-search check: min_full_search_margin is None
    """
    check_finite_number(min_peak_margin, "min_peak_margin", minimum=0.0)
    if min_full_search_margin is not None:
        check_finite_number(min_full_search_margin, "min_full_search_margin", minimum=-2.0, maximum=2.0)
    check_finite_number(full_search_reach, "full_search_reach", minimum=0, integer=True)
    if full_search_reach and min_full_search_margin is None:
        raise ValueError("full_search_reach > 0 needs the full-search check: min_full_search_margin is None")


def _check_map(x: torch.Tensor, name: str, like: torch.Tensor) -> None:
    check_shape(x, name, ["B", "1", "H", "W"])
    if x.shape != like.shape:
        raise ValueError(f"{name} {tuple(x.shape)} must have p_out's shape {tuple(like.shape)}")


def screen_p_out(
    p_out: torch.Tensor,
    disparity: torch.Tensor,
    margin: int,
    peak_margin: torch.Tensor | None = None,
    min_peak_margin: float = 0.0,
    full_search_margin: torch.Tensor | None = None,
    min_full_search_margin: float | None = None,
    full_search_reach: int = 0,
) -> torch.Tensor:
    """``p_out`` where a pixel may be validated, ``inf`` within ``margin`` of a raw-disparity step
    or of the frame's edge (where the window hangs over the border), with ``peak_margin`` where
    it is below ``min_peak_margin`` (an ambiguous match) and, with ``full_search_margin``
    (:func:`~kstereo.matching.verification.full_search_margin`), where it is below
    ``min_full_search_margin`` (another disparity of the range matches better) or, with
    ``full_search_reach``, within that many px of such a pixel.

    The reach screens window fattening beside a wrong raw surface: where the coarse-to-fine
    search carried a foreground's disparity over the background, the full-resolution check
    refuses the background pixels whose windows see the background alone, but the ones within
    half a window of the true edge still match the foreground best and pass it. They lie within
    ``window // 2`` of a refused pixel, with no step of the raw map nearby (the step is where
    the fattening stops, further out). See :data:`FULL_SEARCH_REACH` for what it costs.

    ``screen_p_out(...) <= threshold`` is the semi-dense map; ``margin=0``,
    ``min_peak_margin=0`` and ``min_full_search_margin=None`` return ``p_out``.

    Shape:
        - p_out, disparity, peak_margin, full_search_margin: :math:`(B, 1, H, W)`
        - Output: :math:`(B, 1, H, W)`

    Example:
        >>> d = torch.tensor([5.0, 5, 5, 5, 5, 9, 9, 9, 9, 9]).repeat(1, 1, 3, 1)  # 3 rows
        >>> screen_p_out(torch.zeros_like(d), d, 1)[0, 0, 1].tolist()  # the middle row
        [inf, 0.0, 0.0, inf, inf, inf, inf, 0.0, 0.0, inf]
        >>> margins = torch.full_like(d, 0.5)
        >>> margins[..., 1] = 0.1
        >>> screen_p_out(torch.zeros_like(d), d, 1, margins, 0.2)[0, 0, 1].tolist()
        [inf, inf, 0.0, inf, inf, inf, inf, 0.0, 0.0, inf]
        >>> d = torch.tensor([[[[5.0, 5, 5, 5, 9, 9, 9, 9]]]])
        >>> full = torch.tensor([[[[-0.1, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.0]]]])
        >>> p = torch.zeros_like(d)
        >>> screen_p_out(p, d, 0, full_search_margin=full, min_full_search_margin=0.0)[0, 0, 0].tolist()
        [inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        >>> reach = {"full_search_margin": full, "min_full_search_margin": 0.0, "full_search_reach": 2}
        >>> screen_p_out(p, d, 0, **reach)[0, 0, 0].tolist()
        [inf, inf, inf, 0.0, 0.0, 0.0, 0.0, 0.0]
    """
    check_screens(min_peak_margin, min_full_search_margin, full_search_reach)
    refused = near_discontinuity(disparity, margin) | _near_frame_edge(disparity, margin) if margin else None
    if min_peak_margin > 0:
        if peak_margin is None:
            raise ValueError("min_peak_margin > 0 needs the peak_margin map (the matcher's peak_margin cue)")
        _check_map(peak_margin, "peak_margin", p_out)
        ambiguous = peak_margin < min_peak_margin
        refused = ambiguous if refused is None else refused | ambiguous
    if min_full_search_margin is not None:
        if full_search_margin is None:
            raise ValueError("min_full_search_margin needs the full_search_margin map (kstereo.matching.verification)")
        _check_map(full_search_margin, "full_search_margin", p_out)
        beaten = full_search_margin < min_full_search_margin
        if full_search_reach:
            beaten = _dilate(beaten, full_search_reach)
        refused = beaten if refused is None else refused | beaten
    if refused is None:
        return p_out
    return torch.where(refused, torch.full_like(p_out, float("inf")), p_out)
