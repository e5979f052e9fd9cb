"""Compiled CPU kernels (numba) that evaluate ZNCC at per-pixel candidate disparities.

They compute exactly what :func:`kstereo.matching.zncc.zncc_cost_volume` defines, but on
the candidates only: the coarse-to-fine matcher needs ``O(radius)`` candidates per pixel
instead of the whole range, which no dense tensor formulation exploits on a CPU. Windows
inside both images take a fast path with precomputed window statistics (one multiply-add
per window element); the others are summed over the overlap as the PyTorch reference does.
The band search itself, vectorised along rows, is in :mod:`kstereo.matching._zncc_band`.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange, uintp

#: Rows of :func:`window_stats`' parallel chunks: each slides its column sums down its rows.
_STATS_ROWS = 32


@njit(cache=True, inline="always", error_model="numpy")
def _slide_columns(image, y, half, col_s, col_ss):
    """Move the column sums of rows ``y - 1 +- half`` down one row (to ``y +- half``)."""
    for c in range(image.shape[0]):
        new, old = image[c, y + half], image[c, y - half - 1]
        for x in range(image.shape[2]):
            a, b = new[x], old[x]
            col_s[x] += np.float64(a) - np.float64(b)
            col_ss[x] += np.float64(a * a) - np.float64(b * b)


@njit(cache=True, inline="always", error_model="numpy")
def seven_column_sum(col, i):
    """``col[i] + col[i + 1] + ... + col[i + 6]``, added from the left (unsigned ``i``): the default
    7 px window's sum, written out so that a loop over ``i`` vectorises."""
    u1, u2, u3, u4, u5, u6 = uintp(1), uintp(2), uintp(3), uintp(4), uintp(5), uintp(6)
    return col[i] + col[i + u1] + col[i + u2] + col[i + u3] + col[i + u4] + col[i + u5] + col[i + u6]


@njit(cache=True, inline="always", error_model="numpy")
def row_window_sums(col, half, start, stop, lead, shift, out):
    """``out[x - shift] = col[x - lead] + ... + col[x - lead + 2 half]`` for ``x`` in
    ``start..stop - 1`` (unsigned, ``start >= lead`` and ``start >= shift``): each window's
    ``2 * half + 1`` column sums along a row, added from the left.

    The default 7 px window gets one loop of seven loads a pixel; other windows a pass per
    column, which loads and stores ``out`` each time. Both add in the same order: the same
    numbers.
    """
    start, stop, lead, shift = uintp(start), uintp(stop), uintp(lead), uintp(shift)
    if half == 3:
        for x in range(start, stop):
            out[x - shift] = seven_column_sum(col, x - lead)
        return
    for x in range(start, stop):
        out[x - shift] = 0.0
    for j in range(2 * half + 1):
        step = uintp(j)
        for x in range(start, stop):
            out[x - shift] += col[x - lead + step]


@njit(cache=True, parallel=True, error_model="numpy")
def window_stats(image: np.ndarray, half: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of every full ``(2*half+1)^2`` window over all channels.

    Only entries whose window lies inside the image are filled (and used by the kernels).
    Each chunk of rows slides its column sums down (two rows a step, not ``2 * half + 1``)
    and adds ``2 * half + 1`` columns along the row, a loop that vectorises; squares are
    rounded to float32 and everything is summed in float64.
    """
    channels, height, width = image.shape
    k = 2 * half + 1
    n = channels * k * k
    mean = np.zeros((height, width), np.float64)
    var = np.zeros((height, width), np.float64)
    rows, cols = height - 2 * half, width - 2 * half
    if rows <= 0 or cols <= 0:
        return mean, var
    n_chunks = (rows + _STATS_ROWS - 1) // _STATS_ROWS
    for chunk in prange(n_chunks):
        y0, y1 = half + chunk * _STATS_ROWS, min(half + (chunk + 1) * _STATS_ROWS, height - half)
        col_s = np.zeros(width, np.float64)
        col_ss = np.zeros(width, np.float64)
        s = np.empty(cols, np.float64)
        ss = np.empty(cols, np.float64)
        for c in range(channels):
            for yy in range(y0 - half, y0 + half + 1):
                for x in range(width):
                    v = image[c, yy, x]
                    col_s[x] += v
                    col_ss[x] += v * v
        for y in range(y0, y1):
            if y > y0:
                _slide_columns(image, y, half, col_s, col_ss)
            row_window_sums(col_s, half, 0, cols, 0, 0, s)
            row_window_sums(col_ss, half, 0, cols, 0, 0, ss)
            for x in range(cols):
                m = s[x] / n
                mean[y, x + half] = m
                var[y, x + half] = max(ss[x] / n - m * m, 0.0)
    return mean, var


@njit(cache=True, inline="always")
def _zncc_overlap(left, right, y, x, d, half, eps):
    channels, height, width = left.shape
    # the rows and columns inside both images form one rectangle of the window: loop over it
    i0, i1 = max(-half, -y), min(half, height - 1 - y)
    j0, j1 = max(-half, -x, d - x), min(half, width - 1 - x, width - 1 - x + d)
    cnt = max(0, i1 - i0 + 1) * max(0, j1 - j0 + 1)
    if cnt == 0:
        return 0.0, False
    s_l = 0.0
    s_r = 0.0
    s_ll = 0.0
    s_rr = 0.0
    s_lr = 0.0
    for i in range(i0, i1 + 1):
        yy = y + i
        for j in range(j0, j1 + 1):
            xx = x + j
            for c in range(channels):
                a = left[c, yy, xx]
                b = right[c, yy, xx - d]
                s_l += a
                s_r += b
                s_ll += a * a
                s_rr += b * b
                s_lr += a * b
    n = cnt * channels
    m_l = s_l / n
    m_r = s_r / n
    v_l = max(s_ll / n - m_l * m_l, 0.0)
    v_r = max(s_rr / n - m_r * m_r, 0.0)
    prod = v_l * v_r
    if prod <= eps:
        return 0.0, False
    z = (s_lr / n - m_l * m_r) / np.sqrt(prod)
    return min(max(z, -1.0), 1.0), cnt == (2 * half + 1) ** 2


@njit(cache=True, inline="always")
def column_product(left, right, y, xc, d, half):
    """Sum over the window's rows and all channels of left(., xc) * right(., xc - d)."""
    acc = 0.0
    for c in range(left.shape[0]):
        for i in range(-half, half + 1):
            acc += left[c, y + i, xc] * right[c, y + i, xc - d]
    return acc


@njit(cache=True, inline="always")
def _zncc_pixel(left, right, mean_l, var_l, mean_r, var_r, y, x, d, half, eps, cols, stamp, run):
    """ZNCC at one pixel and disparity: (value, window fully inside and textured).

    Reuses column products of neighbouring pixels of the row:

    ``cols[d, xc]`` holds the column product of row ``y`` when ``stamp[d, xc] == y``: pixels
    of a row that test the same disparity share all but one column of their windows.
    ``run[d]`` holds ``(y, x, window sum)`` of the last full window at disparity ``d``: when
    it is the left neighbour, the window sum is slid by one column (two column products)
    instead of summing all ``2 * half + 1``.
    """
    channels, height, width = left.shape
    if d < 0 or d > x + half:
        return 0.0, False
    if y >= half and y < height - half and x >= half and x < width - half and x - d - half >= 0:
        prod = var_l[y, x] * var_r[y, x - d]
        if prod <= eps:
            return 0.0, False
        if run[d, 0] == y and run[d, 1] == x - 1:  # slide the neighbour's window by a column
            xc = x + half
            if stamp[d, xc] != y:
                cols[d, xc] = column_product(left, right, y, xc, d, half)
                stamp[d, xc] = y
            s_lr = run[d, 2] + cols[d, xc] - cols[d, x - half - 1]
        else:
            s_lr = 0.0
            for j in range(-half, half + 1):
                xc = x + j
                if stamp[d, xc] != y:
                    cols[d, xc] = column_product(left, right, y, xc, d, half)
                    stamp[d, xc] = y
                s_lr += cols[d, xc]
        run[d, 0] = y
        run[d, 1] = x
        run[d, 2] = s_lr
        n = channels * (2 * half + 1) ** 2
        z = (s_lr / n - mean_l[y, x] * mean_r[y, x - d]) / np.sqrt(prod)
        return min(max(z, -1.0), 1.0), True
    return _zncc_overlap(left, right, y, x, d, half, eps)


@njit(cache=True, parallel=True)
def zncc_at_candidates(left, right, candidates, half, eps, mean_l, var_l, mean_r, var_r, n_chunks):
    """ZNCC of ``left`` (C,H,W) against ``right`` at ``candidates`` (K,H,W) int disparities."""
    _, height, width = left.shape
    k_count = candidates.shape[0]
    d_top = max(0, candidates.max()) + 1
    out = np.zeros((k_count, height, width), np.float32)
    valid = np.zeros((k_count, height, width), np.bool_)
    n_chunks = max(1, min(height, n_chunks))
    for chunk in prange(n_chunks):
        cols = np.empty((d_top, width), np.float64)
        stamp = np.full((d_top, width), -1, np.int64)
        run = np.full((d_top, 3), -1.0, np.float64)
        for y in range(chunk * height // n_chunks, (chunk + 1) * height // n_chunks):
            for x in range(width):
                for k in range(k_count):
                    z, ok = _zncc_pixel(
                        left,
                        right,
                        mean_l,
                        var_l,
                        mean_r,
                        var_r,
                        y,
                        x,
                        candidates[k, y, x],
                        half,
                        eps,
                        cols,
                        stamp,
                        run,
                    )
                    out[k, y, x] = z
                    valid[k, y, x] = ok
    return out, valid
