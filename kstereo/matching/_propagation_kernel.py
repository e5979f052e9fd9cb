"""Compiled CPU kernels (numba) of :func:`kstereo.matching.propagation.propagate_hypotheses`.

Only the hypotheses that differ from a pixel's own (by more than 1 px) are scored, so smooth
regions cost one ZNCC a pixel and the work concentrates where the raw map has steps. Scores
use the matcher's fast path: the window statistics of :func:`~kstereo.matching._zncc_kernel.
window_stats` and one product sum over the window, in float64.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _score(left, right, mean_l, var_l, mean_r, var_r, y, x, d, half, eps):  # pragma: no cover - compiled
    """ZNCC of the full windows at ``(y, x)`` and ``(y, x - d)``; ``-inf`` if untextured."""
    prod = var_l[y, x] * var_r[y, x - d]
    if prod <= eps:
        return -np.inf
    s_lr = 0.0
    for j in range(-half, half + 1):
        col = 0.0
        for c in range(left.shape[0]):
            for i in range(-half, half + 1):
                col += left[c, y + i, x + j] * right[c, y + i, x + j - d]
        s_lr += col
    n = left.shape[0] * (2 * half + 1) ** 2
    z = (s_lr / n - mean_l[y, x] * mean_r[y, x - d]) / np.sqrt(prod)
    return min(max(z, -1.0), 1.0)


@njit(cache=True, inline="always")
def _score_cached(left, right, stats, y, x, d, half, eps, cols, stamp, key):  # pragma: no cover - compiled
    """:func:`_score` with the window's column products kept in ``cols[d, column]`` while
    ``stamp[d, column] == key``: the pixels of a row re-test mostly the same disparities, so
    each column product is summed once instead of ``2 * half + 1`` times (same sums, same order)."""
    mean_l, var_l, mean_r, var_r = stats
    prod = var_l[y, x] * var_r[y, x - d]
    if prod <= eps:
        return -np.inf
    s_lr = 0.0
    for j in range(-half, half + 1):
        xc = x + j
        if stamp[d, xc] != key:
            col = 0.0
            for c in range(left.shape[0]):
                for i in range(-half, half + 1):
                    col += left[c, y + i, xc] * right[c, y + i, xc - d]
            cols[d, xc] = col
            stamp[d, xc] = key
        s_lr += cols[d, xc]
    n = left.shape[0] * (2 * half + 1) ** 2
    z = (s_lr / n - mean_l[y, x] * mean_r[y, x - d]) / np.sqrt(prod)
    return min(max(z, -1.0), 1.0)


@njit(cache=True, inline="always")
def _inside(y, x, d, reach, half, height, width, d_max):  # pragma: no cover - compiled
    """Whether the windows of ``d - reach .. d + reach`` at ``(y, x)`` lie inside both images."""
    return d >= 0 and d <= d_max and y >= half and y < height - half and x + half < width and x - d - reach - half >= 0


@njit(cache=True, inline="always")
def _best_hypothesis(left, right, stats, current, y, x, offsets, limits, margin, cols, stamp, key, tried):  # noqa: E501
    """The disparity pixel ``(y, x)`` takes this round: the best-scoring neighbour hypothesis
    if it beats the pixel's own score by more than ``margin`` (ties: the first), else its own."""
    dys, dxs = offsets
    reach, half, d_max, eps = limits
    height, width = current.shape
    own = current[y, x]
    if not _inside(y, x, own, reach, half, height, width, d_max):
        return own
    best = _score_cached(left, right, stats, y, x, own, half, eps, cols, stamp, key) + margin
    if best >= 1.0:  # within the margin of a perfect score: cannot be beaten
        return own
    winner, count = own, 0
    for k in range(dys.shape[0]):
        d = current[min(max(y + dys[k], 0), height - 1), min(max(x + dxs[k], 0), width - 1)]
        if abs(d - own) <= 1 or not _inside(y, x, d, reach, half, height, width, d_max):
            continue
        seen = False
        for t in range(count):
            seen = seen or tried[t] == d
        if seen:
            continue
        tried[count] = d
        count += 1
        z = _score_cached(left, right, stats, y, x, d, half, eps, cols, stamp, key)
        if z > best:
            best, winner = z, d
    return winner


@njit(cache=True, parallel=True)
def propagate(
    left, right, mean_l, var_l, mean_r, var_r, disparity, dys, dxs, iterations, radius, d_max, half, eps, margin
):  # pragma: no cover - compiled
    """Adopt a neighbour's disparity where its ZNCC beats the pixel's own by more than ``margin``.

    Each round reads the previous round's map (Jacobi updates: the result does not depend on
    the order of the threads) and revisits only pixels that changed or have a neighbour that
    changed in the round before. A pixel and a hypothesis take part only where the windows of
    every disparity that :func:`rebuild_band` may score, ``+- 2 radius`` around it, lie inside
    both images.
    """
    height, width = disparity.shape
    stats, offsets, limits = (mean_l, var_l, mean_r, var_r), (dys, dxs), (2 * radius, half, d_max, eps)
    current = disparity.copy()
    active = np.ones((height, width), np.bool_)
    n_chunks = min(height, 4 * numba.get_num_threads())
    for round_ in range(iterations):
        following = current.copy()
        for chunk in prange(n_chunks):
            tried = np.empty(dys.shape[0], np.int64)
            cols = np.empty((d_max + 1, width), np.float64)
            stamp = np.full((d_max + 1, width), -1, np.int64)
            for y in range(chunk * height // n_chunks, (chunk + 1) * height // n_chunks):
                key = round_ * height + y  # column products are valid for one row of one round
                for x in range(width):
                    if active[y, x]:
                        following[y, x] = _best_hypothesis(
                            left, right, stats, current, y, x, offsets, limits, margin, cols, stamp, key, tried
                        )
        for y in prange(height):  # next round: the pixels that see a change
            for x in range(width):
                seen = following[y, x] != current[y, x]
                for k in range(dys.shape[0]):
                    yy, xx = min(max(y - dys[k], 0), height - 1), min(max(x - dxs[k], 0), width - 1)
                    seen = seen or following[yy, xx] != current[yy, xx]
                active[y, x] = seen
        current = following
    return current


@njit(cache=True, parallel=True)
def rebuild_band(
    left, right, mean_l, var_l, mean_r, var_r, proposed, changed, radius, d_max, half, eps, best, volume, support
):  # pragma: no cover - compiled
    """Where ``changed``: search ``proposed +- radius``, then write ``best``, ``volume`` and
    ``support`` around the winner as the matcher does (0 where unsupported or untextured)."""
    height, width = proposed.shape
    for y in prange(height):
        for x in range(width):
            if not changed[y, x]:
                continue
            centre, winner, top = proposed[y, x], proposed[y, x], -np.inf
            for k in range(-radius, radius + 1):
                d = centre + k
                if d >= 0 and d <= d_max:
                    z = _score(left, right, mean_l, var_l, mean_r, var_r, y, x, d, half, eps)
                    if z > top:
                        top, winner = z, d
            best[y, x] = winner
            for k in range(-radius, radius + 1):
                d = winner + k
                inside = d >= 0 and d <= d_max and x - d - half >= 0
                z = _score(left, right, mean_l, var_l, mean_r, var_r, y, x, d, half, eps) if inside else -np.inf
                volume[k + radius, y, x] = z if z > -np.inf else 0.0
                support[k + radius, y, x] = d >= 0 and d <= d_max
