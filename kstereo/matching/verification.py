r"""Full-search verification: is the coarse-to-fine match the best one of the whole range?

The coarse-to-fine matcher searches the whole disparity range only at its coarsest level. A
surface whose texture that level cannot see (a fine checkerboard or stripes average to grey
at a quarter of the resolution), or a thin structure whose coarse windows are dominated by
the background, gets a wrong coarse disparity, and the finer levels only search
``+- radius`` around it: they lock onto the best peak nearby, often a strong one (a wrong
period of the texture). Neither the coarsest level's peak margin nor a left-right check
sees this, as both views agree on the wrong period.

The full-search margin asks the full-resolution volume instead:

.. math::
    m = \max_{|d - d_{raw}| \le 1} z(d) - \max_{|d - d_{raw}| > 1} z(d), \quad d \in [0, D]

over the disparities whose full windows lie inside both images and are textured; 2 (no
verdict) where either set is empty. ``m < 0`` means that somewhere else in the range a
window matches better than the coarse-to-fine result. The pipeline searches a quarter past the
matcher's range (:func:`verification_range`): a surface nearer than the range has its best
match there.

The numba kernel (:mod:`kstereo.matching._full_search_kernel`) evaluates every disparity
at every pixel (1 + ``max_disparity`` candidates, against the matcher's 7 past the coarsest
level), sharing each column's products across the windows that hold it; the PyTorch form
builds the full volume (any device, more memory).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from kstereo.core.checks import check_finite_number, check_float_tensor, check_odd
from kstereo.matching._backend import compiled_kernels_apply
from kstereo.matching.zncc import (
    DEFAULT_EPS,
    center_images,
    check_pair_and_disparity,
    check_zncc_settings,
    zncc_cost_volume,
)

__all__ = [
    "FULL_SEARCH_OVERFLOW",
    "MIN_FULL_SEARCH_MARGIN",
    "FullSearchMargin",
    "full_search_margin",
    "verification_range",
]

#: The pipeline's default: a pixel is validated only where its raw disparity (+- 1 px) is the
#: best match of the whole range at full resolution. On the validation scenes of every render
#: profile it lowered the validated share off by more than 1 px (passive 2.6% to 1.3%, ambient
#: 0.22% to 0.06%, the training mixture 1.7% to 1.1%) for 0.5-1.4 points of density.
MIN_FULL_SEARCH_MARGIN = 0.0

#: How far past the matcher's range the pipeline's check searches, as a share of the range
#: (:func:`verification_range`). A surface nearer than the range (its disparity above
#: ``max_disparity``) has no right match inside it; the coarse-to-fine search still gives it
#: one, and a full search of the range alone can agree with it, but its true match lies just
#: past the range and beats it there. On 4 validation scenes of each render profile (640x480,
#: 160 disparities, searched to 200) it lowered the validated share off by more than 1 px of the
#: training mixture from 0.29% to 0.17% (its MAE 0.145 to 0.122 px) and of ``passive`` from
#: 0.33% to 0.27%, left the others' within a pixel or two, and cost 0.03-0.3 points of density.
FULL_SEARCH_OVERFLOW = 0.25


def verification_range(max_disparity: int, width: int, overflow: float = FULL_SEARCH_OVERFLOW) -> int:
    """The disparities ``0..verification_range(...)`` the pipeline's full-search check searches:
    ``max_disparity * (1 + overflow)`` rounded up, below the image ``width``.

    Example:
        >>> verification_range(160, 640), verification_range(80, 741), verification_range(160, 180)
        (200, 100, 179)
    """
    check_finite_number(max_disparity, "max_disparity", minimum=0, integer=True)
    check_finite_number(width, "width", minimum=1, integer=True)
    check_finite_number(overflow, "overflow", minimum=0.0)
    return max(max_disparity, min(math.ceil(max_disparity * (1.0 + overflow)), width - 1))


#: Disparities per chunk of the PyTorch form.
_CHUNK = 32


def _margin_torch(
    left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, max_disparity: int, window: int, eps: float
):
    """The margin from the volume, a chunk of disparities at a time (running maxima: memory
    of one chunk, not of the whole range)."""
    own = torch.full_like(disparity, -math.inf)
    rival = torch.full_like(disparity, -math.inf)
    for start in range(0, max_disparity + 1, _CHUNK):
        stop = min(start + _CHUNK - 1, max_disparity)
        volume, valid = zncc_cost_volume(left, right, stop, window, eps, return_valid=True, min_disparity=start)
        ds = torch.arange(start, stop + 1, device=left.device, dtype=disparity.dtype).view(1, -1, 1, 1)
        near = (ds - disparity).abs() <= 1
        none = torch.full_like(volume, -math.inf)
        own = torch.maximum(own, torch.where(valid & near, volume, none).amax(1, keepdim=True))
        rival = torch.maximum(rival, torch.where(valid & ~near, volume, none).amax(1, keepdim=True))
    verdict = torch.isfinite(own) & torch.isfinite(rival)
    return torch.where(verdict, (own - rival).clamp(-2.0, 2.0), torch.full_like(own, 2.0))


def _margin_numba(
    left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, max_disparity: int, window: int, eps: float
):
    import numba

    from kstereo.matching import _full_search_kernel as full
    from kstereo.matching import _zncc_kernel as kernel

    half = window // 2
    frames = []
    for b in range(left.shape[0]):
        a = np.ascontiguousarray(left[b].float().numpy())
        c = np.ascontiguousarray(right[b].float().numpy())
        d = np.ascontiguousarray(disparity[b, 0].float().numpy())
        stats = (*kernel.window_stats(a, half), *kernel.window_stats(c, half))
        frames.append(
            torch.from_numpy(
                full.full_search_margin(a, c, d, max_disparity, half, eps, *stats, numba.get_num_threads())
            )
        )
    return torch.stack(frames)[:, None]


def full_search_margin(
    left: torch.Tensor,
    right: torch.Tensor,
    disparity: torch.Tensor,
    max_disparity: int,
    window: int = 7,
    eps: float = DEFAULT_EPS,
) -> torch.Tensor:
    r"""How much better ``disparity`` (+- 1 px) matches than any other disparity of the range.

    The ZNCC of every disparity ``0..max_disparity`` at full resolution: the best score within
    1 px of ``disparity`` minus the best one farther away, in [-2, 2]; 2 where no full,
    textured window exists at either (no verdict). Negative: the match is not the range's best.
    On CPU tensors that need no gradient a numba kernel computes it row by row (float32,
    equal to the PyTorch form to float rounding); elsewhere the full volume is built.

    Args:
        left, right: the rectified pair.
        disparity: the raw disparity to verify (integer-valued, e.g. the matcher's ``d_raw``).
        max_disparity: the range searched, ``0..max_disparity``.
        window: odd side of the correlation window (the matcher's).
        eps: textureless floor on the product of the window variances.

    Raises:
        ValueError: if a shape is wrong, the images are not finite or a setting is out of range.
        TypeError: if an input is not a floating-point tensor.

    Shape:
        - left, right: :math:`(B, C, H, W)`
        - disparity, output: :math:`(B, 1, H, W)`

    Example:
        >>> row = torch.rand(1, 1, 1, 64).repeat(1, 1, 12, 1)
        >>> left, right = row[..., :-6], row[..., 6:]       # left(x) = right(x - 6)
        >>> good = full_search_margin(left, right, torch.full((1, 1, 12, 58), 6.0), 20, window=5)
        >>> bad = full_search_margin(left, right, torch.full((1, 1, 12, 58), 13.0), 20, window=5)
        >>> bool(good[0, 0, 6, 40] > 0), bool(bad[0, 0, 6, 40] < 0)
        (True, True)
    """
    check_pair_and_disparity(left, right, disparity)
    check_float_tensor(disparity, "disparity")
    if not torch.isfinite(disparity).all():
        raise ValueError("disparity must be finite")
    check_odd(window, "window")
    check_finite_number(eps, "eps", minimum=0.0, strict=True)
    check_zncc_settings(max_disparity, window, left.shape[-1])
    return full_search_margin_unchecked(left, right, disparity, max_disparity, window, eps)


def full_search_margin_unchecked(left, right, disparity, max_disparity: int, window: int = 7, eps: float = DEFAULT_EPS):
    """:func:`full_search_margin` without its input checks, for callers whose pair and raw
    disparity are the matcher's own, already checked (the pipeline), so that a frame is not
    scanned twice for non-finite values."""
    left, right = center_images(left), center_images(right)
    with torch.no_grad():
        if compiled_kernels_apply(left, right, disparity):
            margin = _margin_numba(left, right, disparity, max_disparity, window, eps)
        else:
            margin = _margin_torch(left, right, disparity, max_disparity, window, eps)
    return margin.to(device=left.device, dtype=left.dtype)


class FullSearchMargin(nn.Module):
    """Module form of :func:`full_search_margin` (no parameters).

    Args:
        max_disparity: the range searched, ``0..max_disparity``.
        window: odd side of the correlation window.

    Shape:
        - left, right: :math:`(B, C, H, W)`; disparity: :math:`(B, 1, H, W)`
        - Output: :math:`(B, 1, H, W)`

    Example:
        >>> left = torch.rand(1, 1, 16, 40)
        >>> margin = FullSearchMargin(max_disparity=8, window=5)
        >>> margin(left, torch.roll(left, -3, dims=-1), torch.full((1, 1, 16, 40), 3.0)).shape
        torch.Size([1, 1, 16, 40])
    """

    def __init__(self, max_disparity: int, window: int = 7) -> None:
        super().__init__()
        check_finite_number(max_disparity, "max_disparity", minimum=1, integer=True)
        check_odd(window, "window")
        self.max_disparity = max_disparity
        self.window = window

    def forward(self, left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
        return full_search_margin(left, right, disparity, self.max_disparity, self.window)

    def extra_repr(self) -> str:
        return f"max_disparity={self.max_disparity}, window={self.window}"
