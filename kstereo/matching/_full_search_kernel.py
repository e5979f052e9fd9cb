"""The full-search margin (numba): every disparity of the range at full resolution.

Rows are split into a few chunks, one per thread. Within a chunk, each disparity's column
products ``sum_rows left(., xc) * right(., xc - d)`` slide down the image: the next row adds
the product of the row entering the window and subtracts the one leaving it, two
multiply-adds per column instead of ``2 * half + 1``. Along a row, a window's sum is
``2 * half + 1`` of those columns, and the scores and running maxima are plain loops over
contiguous float32 arrays (they vectorise), two disparities a pass. The ZNCC is compared
without its left factor ``1 / sigma_L``, which is the same for every disparity of a pixel and
applied once at the end.
It computes what :func:`kstereo.matching.verification._margin_torch` computes from the full
volume, in float32 (the two agree to float rounding, not bit for bit).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange, uintp

#: Below every score: "no candidate yet".
_NONE = np.float32(-1e30)


@njit(cache=True, error_model="numpy")
def _slide_columns(left, right, y, half, max_disparity, cols, first):
    """``cols[d, xc]``: the column products of row ``y``'s window, from row ``y - 1``'s unless
    ``first`` (then summed over the whole window)."""
    channels, _, width = left.shape
    for d in range(max_disparity + 1):
        ud = uintp(d)
        col = cols[d]
        if first:
            for xc in range(ud, uintp(width)):
                col[xc] = 0.0
            for c in range(channels):
                for i in range(-half, half + 1):
                    lr, rr = left[c, y + i], right[c, y + i]
                    for xc in range(ud, uintp(width)):
                        col[xc] += lr[xc] * rr[xc - ud]
        else:
            for c in range(channels):
                new_l, new_r = left[c, y + half], right[c, y + half]
                old_l, old_r = left[c, y - half - 1], right[c, y - half - 1]
                for xc in range(ud, uintp(width)):
                    col[xc] += new_l[xc] * new_r[xc - ud] - old_l[xc] * old_r[xc - ud]


@njit(cache=True, error_model="numpy", inline="always")
def _scores(cols, d, half, x_end, n_mean_l, floor_l, mean_r, inv_r, var_r, sums):
    """``sums[x]``: disparity ``d``'s scores along the row (``_NONE`` for textureless pairs)."""
    x_start = uintp(max(half, d + half))  # the right window inside the image
    ud = uintp(d)
    col = cols[d]
    for x in range(x_start, x_end):
        sums[x] = 0.0
    for j in range(2 * half + 1):
        for x in range(x_start, x_end):
            sums[x] += col[x - uintp(half) + uintp(j)]
    for x in range(x_start, x_end):
        # n * cov / sigma_R: the ZNCC times n * sigma_L, the same factor for every d of x
        score = (sums[x] - n_mean_l[x] * mean_r[x - ud]) * inv_r[x - ud]
        sums[x] = score if var_r[x - ud] > floor_l[x] else _NONE


@njit(cache=True, error_model="numpy")
def _row_margin(y, half, max_disparity, cols, d_raw, left_stats, right_stats, out, buffers):
    """Row ``y``'s margins from its column products (see :func:`full_search_margin`)."""
    n_mean_l, inv_l, floor_l = left_stats
    mean_r, inv_r, var_r = right_stats
    sums, own, rival = buffers
    width = cols.shape[1]
    x_end = uintp(width - half)
    own[:] = _NONE
    rival[:] = _NONE
    d_top = min(max_disparity, width - 2 * half - 1)  # the last disparity with a window inside
    for d in range(0, d_top + 1, 2):
        # two disparities a pass: the running maxima are read and written once for both
        _scores(cols, d, half, x_end, n_mean_l, floor_l, mean_r, inv_r, var_r, sums[0])
        if d + 1 <= d_top:
            _scores(cols, d + 1, half, x_end, n_mean_l, floor_l, mean_r, inv_r, var_r, sums[1])
        else:
            sums[1][:] = _NONE
        x_start = uintp(max(half, d + half))
        if d + 1 + half > x_start:  # d + 1's first window starts a pixel later: no score there
            sums[1][x_start] = _NONE
        fa, fb = np.float32(d), np.float32(d + 1)
        score_a, score_b = sums[0], sums[1]
        for x in range(x_start, x_end):
            ra, rb = fa - d_raw[x], fb - d_raw[x]
            near_a, near_b = ra * ra <= 1.0, rb * rb <= 1.0
            a, b = score_a[x], score_b[x]
            # selects, not max(): numba's max() branches and keeps the loop scalar
            o = own[x]
            o = a if (a > o) & near_a else o
            own[x] = b if (b > o) & near_b else o
            r = rival[x]
            r = a if (a > r) & (not near_a) else r
            rival[x] = b if (b > r) & (not near_b) else r
    for x in range(half, width - half):
        if own[x] > _NONE and rival[x] > _NONE:
            z_own = min(max(own[x] * inv_l[x], -1.0), 1.0)
            z_rival = min(max(rival[x] * inv_l[x], -1.0), 1.0)
            out[y, x] = z_own - z_rival


@njit(cache=True, parallel=True, error_model="numpy")
def full_search_margin(left, right, disparity, max_disparity, half, eps, mean_l, var_l, mean_r, var_r, n_chunks):
    """``max z(d_raw +- 1) - max z(elsewhere)`` over ``0..max_disparity`` for a (C, H, W) pair
    and its (H, W) float raw disparity; 2 where either set has no full textured window."""
    channels, height, width = left.shape
    n = channels * (2 * half + 1) ** 2
    out = np.full((height, width), np.float32(2.0), np.float32)
    rows = height - 2 * half
    if rows <= 0:
        return out
    n_chunks = max(1, min(rows, n_chunks))
    # float32 statistics, once for the frame; textured: var_L * var_R > eps, i.e. var_R > eps / var_L
    left_stats = (
        (n * mean_l).astype(np.float32),
        (1.0 / (n * np.sqrt(np.maximum(var_l, 1e-30)))).astype(np.float32),
        np.where(var_l > 0, eps / np.maximum(var_l, 1e-300), np.inf).astype(np.float32),
    )
    right_stats = (
        mean_r.astype(np.float32),
        (1.0 / np.sqrt(np.maximum(var_r, 1e-30))).astype(np.float32),
        var_r.astype(np.float32),
    )
    for chunk in prange(n_chunks):
        cols = np.zeros((max_disparity + 1, width), np.float32)
        buffers = (np.zeros((2, width), np.float32), np.zeros(width, np.float32), np.zeros(width, np.float32))
        y0 = half + chunk * rows // n_chunks
        y1 = half + (chunk + 1) * rows // n_chunks
        for y in range(y0, y1):
            _slide_columns(left, right, y, half, max_disparity, cols, y == y0)
            row_left = (left_stats[0][y], left_stats[1][y], left_stats[2][y])
            row_right = (right_stats[0][y], right_stats[1][y], right_stats[2][y])
            _row_margin(y, half, max_disparity, cols, disparity[y], row_left, row_right, out, buffers)
    return out
