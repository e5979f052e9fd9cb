"""Compiled CPU kernels (numba) of :class:`~kstereo.models.FusedRefiner`: the finest pooling
level's statistics in one pass, and the context of chosen pixels only.

The finest level pools 2x2 blocks of the stem output, the largest tensor of the frame; as
three tensor operations (max, sum, min over the four phases) it is read three times, and the
statistics are then concatenated for the level's convolution. :func:`first_block_stats` reads
each block once and writes the concatenation directly.

Refining a frame's candidates alone, the per-pixel layers read the context (the stem and the
upsampled levels) at those pixels; upsampling whole bands and gathering from them would write
every pixel to read a few. Each level is first interpolated between its rows for every row of
the band (:func:`rows_between`, cheap: the grids are 2 to 16 times narrower than the frame);
the kernel then copies each pixel's stem row and interpolates each level between two columns,
with the sampling of :func:`~kstereo.layers.context.upsample_level` (an exact factor, edges
replicated), into one row, so that the layers reading the context take one product.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, parallel=True, error_model="numpy")
def first_block_stats(stem, out):  # pragma: no cover
    """``out[b, y, x]``: ``[max | mean | min]`` over channels of ``stem``'s 2x2 block at ``(2y, 2x)``
    (channels-last ``(B, H, W, C)`` with even ``H`` and ``W``), the mean as ``((a + b) + c + d) / 4``."""
    batch, height, width, channels = stem.shape
    for row in prange(batch * (height // 2)):
        b, y = row // (height // 2), 2 * (row % (height // 2))
        for x in range(0, width, 2):
            o = out[b, y // 2, x // 2]
            for c in range(channels):
                p, q, r, s = stem[b, y, x, c], stem[b, y, x + 1, c], stem[b, y + 1, x, c], stem[b, y + 1, x + 1, c]
                o[c] = max(max(p, q), max(r, s))
                o[channels + c] = (p + q + r + s) / 4
                o[2 * channels + c] = min(min(p, q), min(r, s))


@njit(cache=True, parallel=True, error_model="numpy")
def rows_between(pooled, shift, top, first, weight, rows, out):  # pragma: no cover
    """``out[b, r, x]``: the pooled grid (channels-last ``(B, h, w, C)``) interpolated between its
    rows for band row ``r``, at ``r + top`` of the grid upsampled by ``2 ** shift``, every column
    ``x`` of the grid: the first half of the bilinear sampling of
    :func:`~kstereo.layers.context.upsample_level`, done once per band row instead of per pixel.
    ``first[k]`` and ``weight[k]``: phase ``k``'s first source sample (in the grid padded by one
    sample) and the weight of the second (:func:`~kstereo.layers.context.upsampling_phases`)."""
    batch, height, width, channels = pooled.shape
    for job in prange(batch * rows):
        b, r = job // rows, job % rows
        y = r + top
        ky = y & ((1 << shift) - 1)
        y0 = min(max((y >> shift) + first[ky] - 1, 0), height - 1)
        y1 = min(max((y >> shift) + first[ky], 0), height - 1)
        wy = weight[ky]
        for x in range(width):
            for c in range(channels):
                a = pooled[b, y0, x, c]
                out[b, r, x, c] = a + wy * (pooled[b, y1, x, c] - a)


@njit(cache=True, parallel=True, error_model="numpy")
def gather_context(stem, pixels, between, shifts, first, weight, image, row, column, out):  # pragma: no cover
    """``out[i]``: the context row of pixel ``pixels[i]``: its ``stem`` row (pixel rows of the band),
    then every level upsampled by ``2 ** shifts[j]`` at column ``column[i]`` of band row ``row[i]``
    of image ``image[i]``, channels side by side. ``between[j]``: level ``j`` already interpolated
    between its rows for every band row (:func:`rows_between`); ``first[j, k]``, ``weight[j, k]``:
    as there, for the columns."""
    for i in prange(row.shape[0]):
        b, x, r = image[i], column[i], row[i]
        source = stem[pixels[i]]
        for c in range(stem.shape[1]):
            out[i, c] = source[c]
        channel = stem.shape[1]
        for j in range(len(between)):
            level = between[j]
            width, channels = level.shape[2], level.shape[3]
            s = shifts[j]
            kx = x & ((1 << s) - 1)
            x0 = min(max((x >> s) + first[j, kx] - 1, 0), width - 1)
            x1 = min(max((x >> s) + first[j, kx], 0), width - 1)
            wx = weight[j, kx]
            for c in range(channels):
                left, right = level[b, r, x0, c], level[b, r, x1, c]
                out[i, channel + c] = left + wx * (right - left)
            channel += channels


def phase_tables(windows: tuple[int, ...], dtype: np.dtype) -> tuple[np.ndarray, np.ndarray]:
    """:func:`gather_context`'s ``first`` and ``weight`` for pool ``windows``."""
    from kstereo.layers.context import upsampling_phases

    first = np.zeros((len(windows), max(windows)), np.int64)
    weight = np.zeros((len(windows), max(windows)), dtype)
    for j, window in enumerate(windows):
        for k, (offset, w) in enumerate(upsampling_phases(window)):
            first[j, k], weight[j, k] = offset, w
    return first, weight
