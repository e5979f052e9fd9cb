"""Compiled CPU kernel (numba) of :func:`kstereo.matching.lookalike.lookalike_disagreement`.

The PyTorch form shifts whole frames 24 times and writes a dozen frame-sized temporaries per
shift. This kernel walks each row once per offset with the three sums in row buffers, in the
same order of offsets and the same float32 operations. Its one difference is ``exp``: libm's
scalar ``exp`` would cost more than all the rest, so :func:`_exp` evaluates it with a
polynomial that the compiler vectorises, within a few float32 ulps of PyTorch's.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

_LOG2E = np.float32(1.4426950408889634)
_LN2_HI = np.float32(0.693359375)  # ln 2 split so that n * _LN2_HI is exact for |n| < 256
_LN2_LO = np.float32(-2.12194440e-4)


@njit(inline="always", fastmath=True)
def _accumulate(g, s, d, g_near, d_near, tolerance, behind, ahead, total, mantissa, exponent):
    """Add one offset's weights: ``g_near[x]`` is the neighbour of ``g[x]`` (row views).

    ``exp(x)``, ``x = -2 t^2 <= 0``, is ``2^n * e^r`` with ``n`` the nearest integer to
    ``x / ln 2``: ``e^r`` by a degree-7 Taylor polynomial (``|r| <= ln 2 / 2``), ``2^n`` by
    writing ``n + 127`` into a float32's exponent bits (``exponent`` is viewed as float32).
    Both loops are straight-line code that the compiler vectorises.
    """
    minus_two = np.float32(-2.0)
    for x in range(g.shape[0]):
        t = (g_near[x] - g[x]) * s[x]
        z = max(minus_two * (t * t), np.float32(-87.0))
        n = np.floor(z * _LOG2E + np.float32(0.5))
        r = z - n * _LN2_HI - n * _LN2_LO
        p = np.float32(1.0 / 5040.0)
        p = p * r + np.float32(1.0 / 720.0)
        p = p * r + np.float32(1.0 / 120.0)
        p = p * r + np.float32(1.0 / 24.0)
        p = p * r + np.float32(1.0 / 6.0)
        p = p * r + np.float32(0.5)
        p = p * r + np.float32(1.0)
        mantissa[x] = p * r + np.float32(1.0)
        exponent[x] = (np.int32(n) + np.int32(127)) << np.int32(23)
    scale = exponent.view(np.float32)
    for x in range(g.shape[0]):
        weight = mantissa[x] * scale[x]
        gap = d_near[x] - d[x]
        behind[x] += weight * np.float32(gap < -tolerance)
        ahead[x] += weight * np.float32(gap > tolerance)
        total[x] += weight


@njit(inline="always")
def _padded_row(row, reach, out):
    """``row`` replicated ``reach`` pixels past both ends, so every offset reads a slice."""
    width = row.shape[0]
    out[reach : reach + width] = row
    for x in range(reach):
        out[x] = row[0]
        out[reach + width + x] = row[width - 1]


@njit(cache=True, parallel=True)
def lookalike_rows(
    grey: np.ndarray,
    inv_scale: np.ndarray,
    disparity: np.ndarray,
    dys: np.ndarray,
    dxs: np.ndarray,
    tolerances: np.ndarray,
    out: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """Fill ``out`` ``(B, 2, H, W)`` with the behind / ahead shares of ``(B, H, W)`` inputs.

    Neighbours outside the frame take the nearest border pixel (replicate padding).
    """
    batch, height, width = grey.shape
    reach = max(np.abs(dys).max(), np.abs(dxs).max())
    for row in prange(batch * height):
        b, y = row // height, row % height
        behind = np.zeros(width, np.float32)
        ahead = np.zeros(width, np.float32)
        total = np.zeros(width, np.float32)
        mantissa = np.empty(width, np.float32)
        exponent = np.empty(width, np.int32)
        g_near = np.empty(width + 2 * reach, np.float32)
        d_near = np.empty(width + 2 * reach, np.float32)
        built = -1
        for k in range(dys.shape[0]):
            yy = min(max(y + dys[k], 0), height - 1)
            if yy != built:  # consecutive offsets of one row share it
                _padded_row(grey[b, yy], reach, g_near)
                _padded_row(disparity[b, yy], reach, d_near)
                built = yy
            lo = reach + dxs[k]
            _accumulate(
                grey[b, y],
                inv_scale[b, y],
                disparity[b, y],
                g_near[lo : lo + width],
                d_near[lo : lo + width],
                tolerances[k],
                behind,
                ahead,
                total,
                mantissa,
                exponent,
            )
        for x in range(width):
            out[b, 0, y, x] = behind[x] / total[x]
            out[b, 1, y, x] = ahead[x] / total[x]
