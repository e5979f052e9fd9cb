"""The full-search margin (numba): every disparity of the range at full resolution.

Rows are split into a few chunks, one per thread. Within a chunk, each disparity's column
products ``sum_rows left(., xc) * right(., xc - d)`` slide down the image: the next row adds
the product of the row entering the window and subtracts the one leaving it, two
multiply-adds per column instead of ``2 * half + 1``. A chunk walks its rows
:data:`_ROWS` at a time, disparity by disparity, so a disparity's row of products is read from
memory once for those rows and slid down them in L1.

Along a row, a window's sum is ``2 * half + 1`` of those columns: one loop that loads them all
for the default 7 px window, a pass per column otherwise (the same additions in the same
order, so the same numbers). The scores and the running maxima are plain loops over
contiguous float32 arrays (they vectorise), two disparities a loop. The ZNCC is compared
without its left factor ``1 / sigma_L``, which is the same for every disparity of a pixel and
applied once at the end.

It computes what :func:`kstereo.matching.verification._margin_torch` computes from the full
volume, in float32 (the two agree to float rounding, not bit for bit).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange, uintp

from kstereo.matching._zncc_kernel import row_window_sums, seven_column_sum

#: Below every score: "no candidate yet".
_NONE = np.float32(-1e30)

#: Rows a chunk slides each disparity's column products down before the next disparity.
_ROWS = 8


@njit(cache=True, error_model="numpy", inline="always")
def _slide(left, right, y, half, d, col, fresh):
    """``col[xc]``: disparity ``d``'s column products of row ``y``'s window, from row
    ``y - 1``'s unless ``fresh`` (then summed over the whole window)."""
    channels, _, width = left.shape
    ud = uintp(d)
    if fresh:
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
def _score(total, x, ud, n_mean_l, floor_l, mean_r, inv_r, var_r):
    """``n * cov / sigma_R`` at pixel ``x`` and disparity ``ud`` (the ZNCC times ``n * sigma_L``,
    the same factor for every disparity of the pixel); ``_NONE`` for a textureless pair."""
    score = (total - n_mean_l[x] * mean_r[x - ud]) * inv_r[x - ud]
    return score if var_r[x - ud] > floor_l[x] else _NONE


@njit(cache=True, error_model="numpy", inline="always")
def _keep(x, a, b, d_raw, d, own, rival):
    """Fold disparity ``d``'s score ``a`` and ``d + 1``'s ``b`` into pixel ``x``'s running maxima:
    ``own`` within 1 px of the raw disparity, ``rival`` farther (selects, not ``max()``, which
    branches and keeps the loop scalar)."""
    ra, rb = np.float32(d) - d_raw[x], np.float32(d + 1) - d_raw[x]
    near_a, near_b = ra * ra <= 1.0, rb * rb <= 1.0
    o = own[x]
    o = a if (a > o) & near_a else o
    own[x] = b if (b > o) & near_b else o
    r = rival[x]
    r = a if (a > r) & (not near_a) else r
    rival[x] = b if (b > r) & (not near_b) else r


@njit(cache=True, error_model="numpy", inline="always")
def _window_total(source, x, seven):
    """Pixel ``x``'s window sum: added here from the seven column products around it (``seven``:
    the default window, for which this loop vectorises), else read from the row's sums."""
    return seven_column_sum(source, x - uintp(3)) if seven else source[x]


@njit(cache=True, error_model="numpy", inline="always")
def _pair(d, with_b, half, seven, x_end, left_stats, right_stats, d_raw, sources, maxima):
    """Disparities ``d`` and, ``with_b``, ``d + 1``: their scores from ``sources`` (the two
    disparities' column products for a 7 px window, ``seven``, their window sums otherwise),
    folded into the row's running maxima ``(own, rival)``."""
    n_mean_l, floor_l = left_stats
    mean_r, inv_r, var_r = right_stats
    own, rival = maxima
    source_a, source_b = sources
    ua, ub = uintp(d), uintp(d + 1)
    x_start = uintp(d + half)  # the right window inside the image
    if x_start >= x_end:
        return
    # the first pixel sees d only: d + 1's right window leaves the image there
    a = _score(_window_total(source_a, x_start, seven), x_start, ua, n_mean_l, floor_l, mean_r, inv_r, var_r)
    _keep(x_start, a, _NONE, d_raw, d, own, rival)
    if seven:  # the same loop with a constant ``seven``: a branch inside it costs 5%
        for x in range(x_start + uintp(1), x_end):
            a = _score(_window_total(source_a, x, True), x, ua, n_mean_l, floor_l, mean_r, inv_r, var_r)
            b = _score(_window_total(source_b, x, True), x, ub, n_mean_l, floor_l, mean_r, inv_r, var_r)
            _keep(x, a, b if with_b else _NONE, d_raw, d, own, rival)
        return
    for x in range(x_start + uintp(1), x_end):
        a = _score(_window_total(source_a, x, False), x, ua, n_mean_l, floor_l, mean_r, inv_r, var_r)
        b = _score(_window_total(source_b, x, False), x, ub, n_mean_l, floor_l, mean_r, inv_r, var_r)
        _keep(x, a, b if with_b else _NONE, d_raw, d, own, rival)


@njit(cache=True, error_model="numpy")
def _sweep(y, rows, fresh, images, half, max_disparity, cols, disparity, stats, out, buffers):
    """Rows ``y..y + rows - 1``'s margins (``fresh``: the chunk's first rows, no products yet)."""
    left, right = images
    n_mean_l, inv_l, floor_l, mean_r, inv_r, var_r = stats
    sums, own, rival = buffers
    width = cols.shape[1]
    x_end = uintp(width - half)
    for k in range(rows):
        own[k, :] = _NONE
        rival[k, :] = _NONE
    d_top = min(max_disparity, width - 2 * half - 1)  # the last disparity with a window inside
    seven = half == 3  # the 7 px window's sums are added where they are scored
    for d in range(0, d_top + 1, 2):
        # two disparities a pass: the running maxima are read and written once for both
        with_b = d + 1 <= d_top
        for k in range(rows):
            yk = y + k
            for dd in range(d, d + 2 if with_b else d + 1):
                _slide(left, right, yk, half, dd, cols[dd], fresh and k == 0)
                if not seven:
                    row_window_sums(cols[dd], half, dd + half, x_end, half, 0, sums[dd - d])
            sources = (cols[d], cols[d + 1 if with_b else d]) if seven else (sums[0], sums[1])
            left_stats = (n_mean_l[yk], floor_l[yk])
            right_stats = (mean_r[yk], inv_r[yk], var_r[yk])
            _pair(d, with_b, half, seven, x_end, left_stats, right_stats, disparity[yk], sources, (own[k], rival[k]))
    for k in range(rows):
        yk = y + k
        for x in range(half, width - half):
            if own[k, x] > _NONE and rival[k, x] > _NONE:
                z_own = min(max(own[k, x] * inv_l[yk, x], -1.0), 1.0)
                z_rival = min(max(rival[k, x] * inv_l[yk, x], -1.0), 1.0)
                out[yk, x] = z_own - z_rival


@njit(cache=True, parallel=True, error_model="numpy")
def _float32_stats(mean_l, var_l, mean_r, var_r, n, eps):
    """The scores' float32 factors, once for the frame, a row a thread: ``n * mean_L``,
    ``1 / (n sigma_L)``, the textured floor ``eps / var_L`` on ``var_R`` (``var_L * var_R > eps``),
    ``mean_R``, ``1 / sigma_R`` and ``var_R``."""
    height, width = mean_l.shape
    stats = [np.empty((height, width), np.float32) for _ in range(6)]
    for y in prange(height):
        for x in range(width):
            stats[0][y, x] = n * mean_l[y, x]
            stats[1][y, x] = 1.0 / (n * np.sqrt(max(var_l[y, x], 1e-30)))
            stats[2][y, x] = eps / max(var_l[y, x], 1e-300) if var_l[y, x] > 0 else np.inf
            stats[3][y, x] = mean_r[y, x]
            stats[4][y, x] = 1.0 / np.sqrt(max(var_r[y, x], 1e-30))
            stats[5][y, x] = var_r[y, x]
    return stats[0], stats[1], stats[2], stats[3], stats[4], stats[5]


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
    stats = _float32_stats(mean_l, var_l, mean_r, var_r, n, eps)
    for chunk in prange(n_chunks):
        cols = np.zeros((max_disparity + 1, width), np.float32)
        buffers = (
            np.zeros((2, width), np.float32),
            np.zeros((_ROWS, width), np.float32),
            np.zeros((_ROWS, width), np.float32),
        )
        y0 = half + chunk * rows // n_chunks
        y1 = half + (chunk + 1) * rows // n_chunks
        for y in range(y0, y1, _ROWS):
            rows_here = min(_ROWS, y1 - y)
            _sweep(y, rows_here, y == y0, (left, right), half, max_disparity, cols, disparity, stats, out, buffers)
    return out
