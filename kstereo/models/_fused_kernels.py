"""Compiled CPU kernels (numba) of :class:`~kstereo.models.FusedRefiner`: the finest pooling
level's statistics in one pass, and the context of chosen pixels only.

The finest level pools 2x2 blocks of the stem output, the largest tensor of the frame; as
three tensor operations (max, sum, min over the four phases) it is read three times, and the
statistics are then concatenated for the level's convolution. :func:`first_block_stats` reads
each block once and writes the concatenation directly.

Refining a frame's candidates alone, the per-pixel layers read the context (the stem and the
upsampled levels) at those pixels; upsampling whole bands and gathering from them would write
every pixel to read a few. The kernel copies each pixel's stem row and interpolates each level
straight from its pooled grid, with the sampling of
:func:`~kstereo.layers.context.upsample_level` (an exact factor, edges replicated), into one
row, so that the layers reading the context take one product.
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
def gather_context(stem, pixels, levels, shifts, tops, first, weight, image, row, column, out):  # pragma: no cover
    """``out[i]``: the context row of pixel ``pixels[i]``: its ``stem`` row (pixel rows of the band),
    then every level (channels-last ``(B, h, w, C)`` pooled rows, in order) upsampled by
    ``2 ** shifts[j]`` at ``(image[i], row[i] + tops[j], column[i])``, channels side by side.
    ``first[j, k]`` and ``weight[j, k]``: phase ``k``'s first source sample (in the grid padded by
    one sample) and the weight of the second (:func:`~kstereo.layers.context.upsampling_phases`)."""
    for i in prange(row.shape[0]):
        b, x = image[i], column[i]
        source = stem[pixels[i]]
        for c in range(stem.shape[1]):
            out[i, c] = source[c]
        channel = stem.shape[1]
        for j in range(len(levels)):
            pooled = levels[j]
            height, width, channels = pooled.shape[1], pooled.shape[2], pooled.shape[3]
            s = shifts[j]
            y = row[i] + tops[j]
            ky, kx = y & ((1 << s) - 1), x & ((1 << s) - 1)
            y0 = min(max((y >> s) + first[j, ky] - 1, 0), height - 1)
            y1 = min(max((y >> s) + first[j, ky], 0), height - 1)
            x0 = min(max((x >> s) + first[j, kx] - 1, 0), width - 1)
            x1 = min(max((x >> s) + first[j, kx], 0), width - 1)
            wy, wx = weight[j, ky], weight[j, kx]
            for c in range(channels):
                a, below = pooled[b, y0, x0, c], pooled[b, y1, x0, c]
                left = a + wy * (below - a)
                a, below = pooled[b, y0, x1, c], pooled[b, y1, x1, c]
                right = a + wy * (below - a)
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
