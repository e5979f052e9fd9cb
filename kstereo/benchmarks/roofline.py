"""This CPU's arithmetic peak (from its flags and clock) and the work each pipeline stage must do.

The peak is ``cores x FMA pipes x SIMD lanes x clock``: the lanes come from the widest vector
flag (``avx512f``: 16 float32, ``avx2``/``avx``: 8, else 4), the FMA pipes per core are 2 on
every x86 core with ``fma`` since Haswell and Zen (1 without it), the clock is the nominal
``cpu MHz`` of ``/proc/cpuinfo`` (turbo is not counted). A stage's bound is its multiply-adds
divided by that peak: no schedule of the same arithmetic can be faster.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cpu_peak", "full_search_ops_per_pixel", "matcher_ops_per_pixel", "refiner_macs_per_pixel"]


def _cpuinfo() -> tuple[set[str], float]:
    flags: set[str] = set()
    mhz = 0.0
    text = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "flags" and not flags:
            flags = set(value.split())
        elif key.strip() == "cpu MHz" and not mhz:
            mhz = float(value)
    return flags, mhz


def cpu_peak(threads: int | None = None) -> dict:
    """Multiply-adds per second of ``threads`` cores (all of them by default), float32 and float64.

    Example:
        >>> peak = cpu_peak(1)
        >>> peak["float64_macs_per_s"] * 2 == peak["float32_macs_per_s"]
        True
    """
    flags, mhz = _cpuinfo()
    lanes = 16 if "avx512f" in flags else 8 if ("avx2" in flags or "avx" in flags) else 4
    pipes = 2 if "fma" in flags else 1
    cores = threads if threads is not None else os.cpu_count() or 1
    per_s = cores * pipes * lanes * mhz * 1e6
    how = f"{cores} cores x {pipes} FMA pipes x {lanes} float32 lanes x {mhz:.0f} MHz"
    return {"float32_macs_per_s": per_s, "float64_macs_per_s": per_s / 2, "how": how}


def refiner_macs_per_pixel(refiner) -> float:
    """Multiply-adds per full-resolution pixel of a refiner's single pass: every convolution's
    weights, the context convolutions at their pooled resolution (1 / window^2)."""
    from torch import nn

    from kstereo.layers import VariationalConv1x1

    context = set(refiner.context.level_convs)
    total = 0.0
    windows = dict(zip(refiner.context.level_convs, refiner.context.windows, strict=True))
    for module in refiner.modules():
        if isinstance(module, VariationalConv1x1):
            total += module.weight_mu.numel()
        elif isinstance(module, nn.Conv2d):
            total += module.weight.numel() / (windows[module] ** 2 if module in context else 1)
    return total


def matcher_ops_per_pixel(matcher) -> float:
    """Vector operations per full-resolution pixel of the band search: per candidate lane, its
    share of the column products (``window`` multiply-adds per column and disparity, each column
    shared by the row's windows) and its window sum (``window`` additions), at every level."""
    window = matcher.window
    total = 0.0
    for level in range(matcher.levels):
        if level == matcher.levels - 1:
            lanes = matcher._level_max(level) + 1  # the full search of the coarsest level
        else:
            lanes = 4 * matcher.radius + 1 if level == 0 else 2 * matcher.radius + 1
        total += lanes * 2 * window / 4**level
    return total


def full_search_ops_per_pixel(max_disparity: int, window: int) -> float:
    """Vector operations per pixel of the full-search verification: per disparity, the sliding
    column update (2 multiply-adds), the window sum (``window`` additions) and the score and
    running maxima (about 6).

    Example:
        >>> full_search_ops_per_pixel(160, 7)
        2415.0
    """
    return float((max_disparity + 1) * (2 + window + 6))
