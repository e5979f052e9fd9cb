"""The coarse-to-fine band search (numba), vectorised across the candidate disparities.

For one row, every column's products ``sum_rows left(., xc) * right(., xc - d)`` are computed
once for a run of consecutive disparities ``d`` starting at the lowest candidate of the pixels
whose windows hold that column: the run is contiguous in memory, so the products vectorise and
every column is shared by the ``2 * half + 1`` pixels whose windows hold it. A pixel's window
sum is then ``2 * half + 1`` additions. A row whose pixels search the same bands as the row
before (a finer level's pairs of rows share their centres; every row of the coarsest full
search does) slides those products down, two per column instead of ``2 * half + 1``. Its ZNCC is
the float64 formula of
:func:`~kstereo.matching._zncc_kernel._zncc_pixel`'s fast path with the inverse window standard
deviations precomputed (a product per score instead of a square root and a division; equal to
float64 rounding).

Candidates outside that fast path (windows that leave either image, a neighbour's centre too
far away for the shared run) take :func:`_zncc_direct`, one at a time. Each product is rounded
to float32 and summed in float64, as in the reference. Windows that only partly overlap the
images (the frame's border, or a right window past the right image's left edge: about 9% of a
640x480 frame's pixels at 160 disparities) add up per-row column sums of each image and column
products cached for the row, instead of summing every window on its own: the same formula, its
sums in another order (float64 rounding apart), with the slow path inlined. What each of these
saved: ``docs/results/implementation_timings.md``.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange, uintp

from kstereo.matching._zncc_kernel import column_product, row_window_sums

#: Pixels of a row segment: with a 7 px window's halo, 64 columns of products per disparity.
SEGMENT = 58


@njit(cache=True, error_model="numpy")
def _row_columns(left, right, y, half, columns):
    """``columns[k, x]``: the sums over row ``y``'s window rows (clipped to the image) of left,
    left^2, right and right^2 (``k = 0..3``) in column ``x``, for the row's partial windows.

    Squares are rounded to float32 and everything is summed in float64, as
    :func:`~kstereo.matching._zncc_kernel._zncc_overlap` does.
    """
    channels, height, width = left.shape
    columns[:] = 0.0
    for c in range(channels):
        for yy in range(max(y - half, 0), min(y + half, height - 1) + 1):
            lr, rr = left[c, yy], right[c, yy]
            for x in range(width):
                a, b = lr[x], rr[x]
                columns[0, x] += a
                columns[1, x] += a * a
                columns[2, x] += b
                columns[3, x] += b * b


@njit(cache=True, inline="always", error_model="numpy")
def _zncc_partial(left, right, y, x, d, half, eps, partial):
    """ZNCC over the part of the window inside both images (``0 <= d <= x + half``): each image's
    sums from row ``y``'s :func:`_row_columns`, the cross sum from column products cached for the
    row (``partial = (columns, products, row stamp)``, the last two ``(d_max + 1, W)``). The
    reference's formula with its sums in another order: its numbers, float64 rounding apart."""
    channels, height, width = left.shape
    r0, r1 = max(y - half, 0), min(y + half, height - 1)
    xa, xb = max(x - half, 0, d), min(x + half, width - 1)  # left columns; right ones are xc - d
    if xb < xa or r1 < r0:
        return 0.0
    n = (r1 - r0 + 1) * (xb - xa + 1) * channels
    columns, cols, stamp = partial
    s_l = s_ll = s_r = s_rr = s_lr = 0.0
    for xc in range(xa, xb + 1):  # column sums: no cancellation, whatever the rest of the row holds
        s_l += columns[0, xc]
        s_ll += columns[1, xc]
        s_r += columns[2, xc - d]
        s_rr += columns[3, xc - d]
        if stamp[d, xc] != y:  # column products of the clipped rows, shared within the row
            acc = 0.0
            for c in range(channels):
                for yy in range(r0, r1 + 1):
                    acc += left[c, yy, xc] * right[c, yy, xc - d]
            cols[d, xc] = acc
            stamp[d, xc] = y
        s_lr += cols[d, xc]
    m_l = s_l / n
    m_r = s_r / n
    prod = max(s_ll / n - m_l * m_l, 0.0) * max(s_rr / n - m_r * m_r, 0.0)
    if prod <= eps:
        return 0.0
    z = (s_lr / n - m_l * m_r) / np.sqrt(prod)
    return min(max(z, -1.0), 1.0)


@njit(cache=True, inline="always", error_model="numpy")
def _zncc_direct(left, right, mean_l, var_l, mean_r, var_r, y, x, d, half, eps, partial):
    """ZNCC at one pixel and disparity, computed on its own: full windows as the reference sums
    them, partial ones by :func:`_zncc_partial`."""
    channels, height, width = left.shape
    if d < 0 or d > x + half:
        return 0.0
    if y >= half and y < height - half and x >= half and x < width - half and x - d - half >= 0:
        prod = var_l[y, x] * var_r[y, x - d]
        if prod <= eps:
            return 0.0
        s_lr = 0.0
        for j in range(-half, half + 1):
            s_lr += column_product(left, right, y, x + j, d, half)
        n = channels * (2 * half + 1) ** 2
        z = (s_lr / n - mean_l[y, x] * mean_r[y, x - d]) / np.sqrt(prod)
        return min(max(z, -1.0), 1.0)
    return _zncc_partial(left, right, y, x, d, half, eps, partial)


@njit(cache=True, inline="always", error_model="numpy")
def _segment_end(lo, top, x0, width, cap):
    """End of the segment from ``x0``: at most :data:`SEGMENT` pixels whose fast lanes
    ``lo..top`` together span at most ``cap`` disparities; and that span ``(dlo, dhi)``."""
    dlo, dhi = lo[x0], top[x0]
    x1 = x0 + 1
    while x1 < min(width, x0 + SEGMENT):
        if top[x1] >= lo[x1]:
            a, b = min(dlo, lo[x1]), max(dhi, top[x1])
            if dhi >= dlo and b - a + 1 > cap:
                break
            dlo, dhi = (a, b) if dhi >= dlo else (lo[x1], top[x1])
        x1 += 1
    return x1, dlo, dhi


@njit(cache=True, inline="always", error_model="numpy")
def _inverse_std(var, out):
    for x in range(var.shape[0]):
        out[x] = 1.0 / np.sqrt(var[x]) if var[x] > 0 else 0.0


@njit(cache=True, inline="always", error_model="numpy")
def _segment_scores(left, right, y, half, x0, x1, dlo, dhi, inv_n, eps, stats, inv_std, rows, scores):
    """``scores[d - dlo, x - x0]``: the fast-path ZNCC of pixels ``x0..x1`` at ``dlo..dhi``
    where ``x - d - half >= 0`` (other entries are left as they are).

    ``rows = (prods, done, slide)``: ``prods[d, xc + half]`` holds the column products, slid
    from the previous row's when ``slide`` (the row before searched the same bands, so it left
    every product this one needs); ``done[d]`` is the column up to which this row has them (the
    segments' halos overlap: a product is slid once). ``inv_std``: the row's inverse window
    standard deviations of each image. Loops run along the row with unsigned indices (no
    negative-index wraparound): they vectorise.
    """
    channels = left.shape[0]
    mean_l, var_l, mean_r, var_r = stats
    prods, done, slide = rows
    uh = uintp(half)
    for d in range(dlo, dhi + 1):
        k = uintp(d - dlo)
        ud = uintp(d)
        col = prods[d]
        first = uintp(max(x0 - half, d))  # right(xc - d) inside the image
        end = uintp(min(x1 + half, left.shape[2]))  # columns past the image serve no full window
        if slide:  # two products a column: the row entering the window and the one leaving it
            first = max(first, uintp(done[d]))
            for c in range(channels):
                new_l, new_r = left[uintp(c), uintp(y + half)], right[uintp(c), uintp(y + half)]
                old_l, old_r = left[uintp(c), uintp(y - half - 1)], right[uintp(c), uintp(y - half - 1)]
                for xc in range(first, end):
                    col[xc + uh] += np.float64(new_l[xc] * new_r[xc - ud]) - np.float64(old_l[xc] * old_r[xc - ud])
        else:
            for xc in range(first, end):
                col[xc + uh] = 0.0
            for c in range(channels):
                for i in range(-half, half + 1):
                    row = uintp(y + i)
                    for xc in range(first, end):  # float32 products, summed as the reference sums them
                        col[xc + uh] += left[uintp(c), row, xc] * right[uintp(c), row, xc - ud]
        done[d] = max(done[d], int(end))
        start = uintp(max(x0, d + half))  # the window inside the right image
        row_window_sums(col, half, start, x1, 0, x0, scores[k])  # col holds column xc at xc + half
        row = uintp(y)
        inv_l, inv_r = inv_std
        for x in range(start, uintp(x1)):
            prod = var_l[row, x] * var_r[row, x - ud]
            v = (scores[k, x - uintp(x0)] * inv_n - mean_l[row, x] * mean_r[row, x - ud]) * (inv_l[x] * inv_r[x - ud])
            # selects, not min() and max(), which branch and keep the loop scalar
            v = 1.0 if v > 1.0 else v
            v = -1.0 if v < -1.0 else v
            scores[k, x - uintp(x0)] = v if prod > eps else 0.0


@njit(cache=True, inline="always", error_model="numpy")
def _fast_pixel(y, x, c, radius, d_max, dlo, x0, scores, truncate, best, margin, volume):
    """Search, margin and volume taps of a pixel whose candidates are all in ``scores`` (rows
    from disparity ``dlo``, columns from pixel ``x0``): the band ``c +- radius`` clipped to
    ``[0, d_max]``, its first best score, and (where ``margin`` has rows) the best score minus
    the best one more than 1 px from it (2 where there is none)."""
    col = x - x0
    first, last = max(c - radius, 0), min(c + radius, d_max)
    best_d = first
    best_z = scores[first - dlo, col]
    for d in range(first + 1, last + 1):  # selects, not branches: which lane wins is unpredictable
        z = scores[d - dlo, col]
        better = z > best_z
        best_d = d if better else best_d
        best_z = z if better else best_z
    best[y, x] = best_d
    if margin.shape[0] > 0:  # only the coarsest level's is kept: the finer levels skip it
        rival = -np.inf
        for d in range(first, best_d - 1):  # more than 1 px below the best...
            z = scores[d - dlo, col]
            rival = z if z > rival else rival
        for d in range(best_d + 2, last + 1):  # ...and above it
            z = scores[d - dlo, col]
            rival = z if z > rival else rival
        margin[y, x] = min(best_z - rival, 2.0)
    if truncate:
        for k in range(max(-radius, -best_d), min(radius, d_max - best_d) + 1):  # taps inside [0, d_max]
            volume[k + radius, y, x] = scores[best_d + k - dlo, col]


@njit(cache=True, inline="always", error_model="numpy")
def _slow_pixel(y, x, c, low, top, dlo, x0, scores, zcol, truncate, setup, stats, out, partial):
    """A pixel with candidates outside the fast lanes ``low..top``: its band's scores gathered
    into ``zcol`` (the others from :func:`_zncc_direct`, 0 where the window leaves the right
    image), then searched as :func:`_fast_pixel` does."""
    left, right, radius, reach, d_max, half, eps = setup
    mean_l, var_l, mean_r, var_r = stats
    best, margin, volume = out
    if c - radius > d_max or c + radius < 0:  # empty band (centre far outside the range): d = 0
        best[y, x] = 0
        if margin.shape[0] > 0:
            margin[y, x] = 0.0
        for k in range(min(radius, d_max) + 1 if truncate else 0):
            volume[k + radius, y, x] = _zncc_direct(
                left, right, mean_l, var_l, mean_r, var_r, y, x, k, half, eps, partial
            )
        return
    for d in range(low, min(c + reach, d_max) + 1):
        if d <= top:
            z = scores[d - dlo, x - x0]
        elif d > x + half:
            z = 0.0
        else:
            z = _zncc_direct(left, right, mean_l, var_l, mean_r, var_r, y, x, d, half, eps, partial)
        zcol[d - low, 0] = z
    _fast_pixel(y, x, c, radius, d_max, low, x, zcol, truncate, best, margin, volume)


@njit(cache=True, inline="always", error_model="numpy")
def _row_support(best, radius, d_max, support, y):
    """Row ``y``'s support mask, tap by tap along the row (contiguous stores that vectorise,
    not seven scattered ones a pixel): ``0 <= best + k <= d_max``, which is where the volume
    has taps."""
    for k in range(2 * radius + 1):
        row = support[k, y]
        for x in range(best.shape[0]):
            d = best[x] + (k - radius)
            row[x] = np.float32(1.0) if (d >= 0) & (d <= d_max) else np.float32(0.0)


@njit(cache=True, inline="always", error_model="numpy")
def _row_bands(center, y, reach, d_max, half, inner_row, lo, top):
    """Row ``y``'s bands: ``lo[x]``, the lowest disparity of pixel ``x``'s band, and ``top[x]``,
    the highest of its fast lanes, whose window lies inside both images (-1 where the window
    does not: those pixels are computed one by one)."""
    width = lo.shape[0]
    for x in range(width):
        c = center[y, x]
        lo[x] = min(max(c - reach, 0), d_max)
        inner = inner_row and half <= x < width - half
        top[x] = min(c + reach, d_max, x - half) if inner else -1


@njit(cache=True, parallel=True, error_model="numpy")
def band_search(
    left, right, center, radius, d_max, half, eps, mean_l, var_l, mean_r, var_r, truncate, with_margin, n_chunks
):
    """Best disparity in ``center +- radius`` (clipped to ``[0, d_max]``) at every pixel.

    With ``truncate`` it also returns the ZNCC at ``best + k`` for ``k = -radius..radius``
    (0 outside ``[0, d_max]``), reusing the search's evaluations, and the support mask
    (``0 <= best + k <= d_max``, written a row at a time once the row's disparities are known).
    With ``with_margin``, ``margin`` is the best score minus the best one more than 1 px from
    it among the candidates (2 where there is none): at a full search, the distinctiveness of
    the match; without, it is empty ``(0, 0)``.
    Rows are split into ``n_chunks`` parallel chunks, each with its own buffers.
    """
    channels, height, width = left.shape
    taps = 2 * radius + 1
    reach = 2 * radius if truncate else radius  # the volume's taps lie within 2 r of the centre
    lanes = 2 * reach + 1
    cap = 2 * lanes + 8  # widest disparity span of a segment (neighbours' centres differ)
    inv_n = 1.0 / (channels * (2 * half + 1) ** 2)
    best = np.zeros((height, width), np.int64)
    margin = np.zeros((height if with_margin else 0, width if with_margin else 0), np.float32)
    volume = np.zeros((taps if truncate else 0, height, width), np.float32)
    support = np.empty((taps if truncate else 0, height, width), np.float32)  # every entry is written
    n_chunks = max(1, min(height, n_chunks))
    stats = (mean_l, var_l, mean_r, var_r)
    setup = (left, right, radius, reach, d_max, half, eps)
    out = (best, margin, volume)
    for chunk in prange(n_chunks):
        # by disparity and column + half; a row writes the products it reads (or slides them from
        # the row before), so no zeros: those are only the stale columns that no pixel reads
        prods = np.empty((d_max + 1, width + 2 * half), np.float64)
        inv_std = (np.empty(width), np.empty(width))  # the row's 1 / sigma, 0 where flat
        done = np.zeros(d_max + 1, np.int64)
        scores = np.empty((cap, SEGMENT), np.float64)
        lo = np.full(width, -1, np.int64)
        top = np.full(width, -1, np.int64)
        prev_lo, prev_top = lo.copy(), top.copy()
        zcol = np.empty((lanes, 1), np.float64)
        columns = np.empty((4, width), np.float64)
        partial = (columns, np.empty((d_max + 1, width), np.float64), np.full((d_max + 1, width), -1, np.int32))
        for y in range(chunk * height // n_chunks, (chunk + 1) * height // n_chunks):
            _row_columns(left, right, y, half, columns)  # every row has partial windows
            _inverse_std(var_l[y], inv_std[0])  # a product per score, not a square root and a division
            _inverse_std(var_r[y], inv_std[1])
            _row_bands(center, y, reach, d_max, half, half <= y < height - half, lo, top)
            # the row before searched the same bands (a finer level's pairs of rows share their
            # centres): slide its column products down instead of summing the window's rows
            slide = y > chunk * height // n_chunks and (lo == prev_lo).all() and (top == prev_top).all()
            done[:] = 0
            x0 = 0
            while x0 < width:
                x1, dlo, dhi = _segment_end(lo, top, x0, width, cap)
                if dhi >= dlo:
                    rows = (prods, done, slide)
                    _segment_scores(left, right, y, half, x0, x1, dlo, dhi, inv_n, eps, stats, inv_std, rows, scores)
                for x in range(x0, x1):
                    c = center[y, x]
                    if top[x] == min(c + reach, d_max) and c - radius <= d_max and c + radius >= 0:
                        _fast_pixel(y, x, c, radius, d_max, dlo, x0, scores, truncate, best, margin, volume)
                    else:
                        _slow_pixel(y, x, c, lo[x], top[x], dlo, x0, scores, zcol, truncate, setup, stats, out, partial)
                x0 = x1
            if truncate:
                _row_support(best[y], radius, d_max, support, y)
            prev_lo[:] = lo
            prev_top[:] = top
    return best, volume, support, margin


@njit(cache=True, parallel=True)
def upsample_center(coarse: np.ndarray, height: int, width: int) -> np.ndarray:
    """Centre of the finer search: twice the disparity of each pixel's parent (``y // 2, x // 2``,
    clamped to the coarse grid, whose floored size may drop the last row or column)."""
    out = np.empty((height, width), np.int64)
    for y in prange(height):
        row = min(y // 2, coarse.shape[0] - 1)
        for x in range(width):
            out[y, x] = 2 * coarse[row, min(x // 2, coarse.shape[1] - 1)]
    return out
