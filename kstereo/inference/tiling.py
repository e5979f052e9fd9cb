"""Refinement in overlapping tiles: bounded memory, the same result as the whole frame."""

from __future__ import annotations

import torch

from kstereo.core.modes import eval_mode
from kstereo.models import BayesianRefiner, FusedRefiner
from kstereo.models.fused import check_mask

__all__ = ["refine_tiled", "tile_halo"]

# Receptive field of the refiner beyond the pooled context, in pixels on each side: the stem
# convolution (1), the local means of d_raw (2) and the 5x5 outlier head (2), rounded up.
LOCAL_REACH = 8


def tile_halo(refiner: BayesianRefiner, tile: int) -> int:
    """Pixels each tile's window extends beyond the tile on every side, with ``tile`` checked.

    Windows start on multiples of the largest pool window (the alignment ``a``), so the
    halo is the receptive field rounded up to ``a``: the bilinear reach of one pooled block on
    each side (``2a``) plus the local layers (:data:`LOCAL_REACH`).

    Example:
        >>> tile_halo(BayesianRefiner(), 128)  # pool windows up to 16
        48
    """
    refiner.context.check_aligned(tile, "tile")
    align = refiner.context.alignment
    return align * -(-(2 * align + LOCAL_REACH) // align)


@torch.no_grad()
def refine_tiled(
    refiner: BayesianRefiner,
    d_raw: torch.Tensor,
    cost_volume: torch.Tensor,
    support: torch.Tensor,
    tile: int,
    fused: bool = True,
    cues: torch.Tensor | None = None,
    mask: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Single-pass refinement in overlapping tiles; equal to the full-frame result.

    Each tile of ``tile x tile`` output pixels is computed from a window grown by
    :func:`tile_halo`, with window origins on the context's pooling grid, so every pooled
    block a kept pixel sees is the one the full frame has. Peak memory grows with the tile,
    not the frame. Each tile runs through :class:`~kstereo.models.FusedRefiner` when
    ``fused`` (the default), else through :meth:`~kstereo.models.BayesianRefiner.predict`. ``cues`` go with the
    other inputs to a refiner that takes them. With ``mask`` (bool, d_raw's shape) only its
    pixels are refined (:meth:`~kstereo.models.FusedRefiner.forward`): the others get
    ``d_raw`` and ``p_out = 1``.

    Shape:
        - Input: d_raw :math:`(B, 1, H, W)`; cost_volume, support :math:`(B, 2r+1, H, W)`;
          cues :math:`(B, K, H, W)` or ``None``; mask :math:`(B, 1, H, W)` or ``None``
        - Output: ``(disparity, p_out)``, each :math:`(B, 1, H, W)`

    Example:
        >>> refiner = BayesianRefiner().eval()
        >>> d, v, s = torch.full((1, 1, 70, 90), 30.0), torch.rand(1, 7, 70, 90), torch.ones(1, 7, 70, 90)
        >>> disparity, p_out = refine_tiled(refiner, d, v, s, tile=32)
        >>> torch.allclose(p_out, refiner.predict(d, v, s).p_out, atol=1e-5)
        True
    """
    halo = tile_halo(refiner, tile)
    if mask is not None:
        check_mask(mask, d_raw)
    height, width = d_raw.shape[-2:]
    disparity = torch.empty_like(d_raw)
    p_out = torch.empty_like(d_raw)
    with eval_mode(refiner):
        run = FusedRefiner(refiner) if fused else refiner.predict  # the single pass, whatever the mode
        for y0 in range(0, height, tile):
            for x0 in range(0, width, tile):
                ys, xs = max(0, y0 - halo), max(0, x0 - halo)
                ye, xe = min(height, y0 + tile + halo), min(width, x0 + tile + halo)
                window = (..., slice(ys, ye), slice(xs, xe))
                tile_cues = None if cues is None else cues[window]
                if fused and mask is not None:
                    out = run(d_raw[window], cost_volume[window], support[window], tile_cues, mask[window])
                else:
                    out = run(d_raw[window], cost_volume[window], support[window], tile_cues)
                yk, xk = min(tile, height - y0), min(tile, width - x0)
                kept = (..., slice(y0 - ys, y0 - ys + yk), slice(x0 - xs, x0 - xs + xk))  # in the window
                place = (..., slice(y0, y0 + yk), slice(x0, x0 + xk))  # in the frame
                disparity[place], p_out[place] = out.disparity[kept], out.p_out[kept]
    if mask is not None and not fused:
        disparity = torch.where(mask, disparity, d_raw)
        p_out = p_out.masked_fill_(~mask, 1.0)
    return disparity, p_out
