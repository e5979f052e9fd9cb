"""The look-alike cues: whether a pixel's similar-looking neighbours agree with its raw disparity.

Window fattening at a depth edge gives a background pixel the foreground's disparity; its
look-alikes (similar intensity, up to 6 px away) are the rest of the background, behind it.
Neither a left-right check nor the ZNCC peak sees this: the fattened match is consistent in
both views and strong. :mod:`kstereo.matching.cues` appends the two shares as the
``lookalike_behind`` and ``lookalike_ahead`` channels.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from kstereo.matching._backend import compiled_kernels_apply

__all__ = ["lookalike_disagreement"]

#: Offsets of the look-alike neighbourhood: 8 directions at 2, 4 and 6 px, reaching past a
#: 7 px window's fattening (3 px) at a cost of 24 shifts instead of a 13 x 13 window's 168.
_LOOKALIKE_OFFSETS = tuple(
    (dy * step, dx * step) for step in (2, 4, 6) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx
)
#: Intensity difference, in window standard deviations, at which a neighbour's weight is e^-2.
_LOOKALIKE_TOLERANCE = 1.0
#: Disparity gap (px) beyond which a neighbour disagrees: slanted surfaces change by up to a
#: quarter pixel per pixel, so ``1 + k / 4`` at ``k`` px.
_LOOKALIKE_GAPS = tuple(1.0 + math.hypot(dy, dx) / 4 for dy, dx in _LOOKALIKE_OFFSETS)


def lookalike_disagreement(grey: torch.Tensor, std: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
    """Share of each pixel's look-alike neighbours whose raw disparity lies behind / ahead of it.

    Neighbours (:data:`_LOOKALIKE_OFFSETS`, replicated at the border) are weighted by
    ``exp(-2 (dI / s)^2)`` with ``dI`` their intensity difference to the pixel and ``s`` its
    window standard deviation (floored at a tenth of the frame's median), so the weights do not
    depend on gain or offset. A neighbour ``k`` px away disagrees when its disparity differs by
    more than ``1 + k / 4`` px (slanted surfaces change by up to a quarter pixel per pixel).

    Shape:
        - grey, std, disparity: :math:`(B, 1, H, W)`
        - Output: :math:`(B, 2, H, W)` in [0, 1]: behind, ahead

    Example:
        >>> grey = torch.zeros(1, 1, 9, 20)
        >>> grey[..., 10:] = 1.0  # an image edge at x = 10 ...
        >>> d = torch.full((1, 1, 9, 20), 5.0)
        >>> d[..., 7:] = 12.0  # ... and the foreground's disparity fattened 3 px past it
        >>> cues = lookalike_disagreement(grey, torch.full_like(grey, 0.5), d)
        >>> [round(float(c), 2) for c in cues[0, :, 4, 8]]  # fattened: its look-alikes lie behind
        [0.6, 0.0]
        >>> [round(float(c), 2) for c in cues[0, :, 4, 12]]  # the foreground itself is fine
        [0.0, 0.0]
    """
    inv_scale = 1.0 / (_LOOKALIKE_TOLERANCE * (std + 0.1 * frame_median(std)).clamp_min(1e-12))
    if _compiled_lookalike(grey, inv_scale, disparity):
        return _lookalike_numba(grey, inv_scale, disparity)
    reach = max(max(abs(dy), abs(dx)) for dy, dx in _LOOKALIKE_OFFSETS)
    height, width = disparity.shape[-2:]
    padded = F.pad(torch.cat([grey, disparity], 1), (reach,) * 4, mode="replicate")
    behind, ahead, total = torch.zeros_like(grey), torch.zeros_like(grey), torch.zeros_like(grey)
    for (dy, dx), tolerance in zip(_LOOKALIKE_OFFSETS, _LOOKALIKE_GAPS, strict=True):
        shifted = padded[..., reach + dy : reach + dy + height, reach + dx : reach + dx + width]
        weight = torch.exp(-2.0 * ((shifted[:, :1] - grey) * inv_scale).square())
        gap = shifted[:, 1:] - disparity
        behind += weight * (gap < -tolerance)
        ahead += weight * (gap > tolerance)
        total += weight
    return torch.cat([behind, ahead], 1) / total


def _compiled_lookalike(*tensors: torch.Tensor) -> bool:
    """Whether the numba kernel can take these: float32 CPU tensors outside autograd."""
    return compiled_kernels_apply(*tensors, dtype=torch.float32)


def _lookalike_numba(grey: torch.Tensor, inv_scale: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
    """:func:`lookalike_disagreement` by :func:`~kstereo.matching._lookalike_kernel.lookalike_rows`."""
    from kstereo.matching._lookalike_kernel import lookalike_rows

    batch, _, height, width = grey.shape
    out = np.empty((batch, 2, height, width), np.float32)
    dys, dxs = (np.array(v, np.int64) for v in zip(*_LOOKALIKE_OFFSETS, strict=True))
    frames = (grey, inv_scale, disparity)
    arrays = (t.detach().expand(batch, 1, height, width)[:, 0].contiguous().numpy() for t in frames)
    lookalike_rows(*arrays, dys, dxs, np.array(_LOOKALIKE_GAPS, np.float32), out)
    return torch.from_numpy(out)


def frame_median(x: torch.Tensor) -> torch.Tensor:
    """Median of each frame, from every 4th row and column (cheap, and stable enough)."""
    return x[..., ::4, ::4].flatten(1).median(1).values.view(-1, 1, 1, 1)
