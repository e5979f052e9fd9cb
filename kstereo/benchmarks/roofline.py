"""This CPU's arithmetic peak (from its flags and clock) and the work each pipeline stage must do.

The peak is ``cores x FMA pipes x SIMD lanes x clock``: the lanes are the width of the FMA
units, the widest vector flag (``avx512f``: 16 float32, ``avx2``/``avx``: 8, else 4) except on
AMD cores whose units are narrower than their instructions (Zen 1 and Zen+, family 23 below
model 0x30: 128-bit units, 4 lanes; Zen 4, family 25 with ``avx512f``: 256-bit, 8 lanes); the
FMA pipes per core are 2 on every x86 core with ``fma`` since Haswell and Zen (1 without it);
the clock is the nominal ``cpu MHz`` of ``/proc/cpuinfo`` (turbo is not counted). A stage's
bound is its multiply-adds divided by that peak: no schedule of the same arithmetic can be faster.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = [
    "cpu_description",
    "cpu_peak",
    "full_search_ops_per_pixel",
    "matcher_ops_per_pixel",
    "refiner_macs",
    "refiner_macs_per_pixel",
]


def _cpuinfo() -> dict[str, str]:
    """The first processor's fields of ``/proc/cpuinfo`` (empty where there is none)."""
    fields: dict[str, str] = {}
    text = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    for line in text.splitlines():
        if not line.strip():
            if fields:
                break  # the first processor's block only
            continue
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    return fields


def _amd_core(family: int, model: int) -> str | None:
    """The Zen generation of an AMD family / model, ``None`` for others."""
    if family == 23:
        return "Zen 1 / Zen+" if model < 0x30 else "Zen 2"
    if family == 25:
        return "Zen 4" if 0x10 <= model < 0x20 or 0x60 <= model < 0x80 or 0xA0 <= model else "Zen 3"
    if family == 26:
        return "Zen 5"
    return None


def _fma_lanes(fields: dict[str, str]) -> int:
    """float32 lanes of one FMA unit (see the module's docstring)."""
    flags = set(fields.get("flags", "").split())
    lanes = 16 if "avx512f" in flags else 8 if ("avx2" in flags or "avx" in flags) else 4
    if fields.get("vendor_id") == "AuthenticAMD":
        core = _amd_core(int(fields.get("cpu family", 0)), int(fields.get("model", 0)))
        if core == "Zen 1 / Zen+":
            lanes = min(lanes, 4)
        elif core == "Zen 4":
            lanes = min(lanes, 8)
    return lanes


def cpu_description() -> str:
    """This CPU in words: model name, vendor family / model, its core generation where known,
    the FMA width the peak assumes and the vector extensions.

    Example:
        >>> isinstance(cpu_description(), str)
        True
    """
    fields = _cpuinfo()
    if not fields:
        return "unknown CPU (no /proc/cpuinfo)"
    family, model = int(fields.get("cpu family", 0)), int(fields.get("model", 0))
    core = _amd_core(family, model) if fields.get("vendor_id") == "AuthenticAMD" else None
    flags = set(fields.get("flags", "").split())
    vectors = "+".join(f for f in ("avx", "avx2", "fma", "avx512f") if f in flags) or "sse"
    core_text = f", {core}" if core else ""
    return (
        f"{fields.get('model name', '?')} (family {family} model {model:#x}{core_text}), "
        f"{32 * _fma_lanes(fields)}-bit FMA units, {vectors}"
    )


def cpu_peak(threads: int | None = None) -> dict:
    """Multiply-adds per second of ``threads`` cores (all of them by default), float32 and float64.

    Example:
        >>> peak = cpu_peak(1)
        >>> peak["float64_macs_per_s"] * 2 == peak["float32_macs_per_s"]
        True
    """
    fields = _cpuinfo()
    flags, mhz = set(fields.get("flags", "").split()), float(fields.get("cpu MHz", 0.0))
    lanes = _fma_lanes(fields)
    pipes = 2 if "fma" in flags else 1
    cores = threads if threads is not None else os.cpu_count() or 1
    per_s = cores * pipes * lanes * mhz * 1e6
    how = f"{cores} cores x {pipes} FMA pipes x {lanes} float32 lanes x {mhz:.0f} MHz"
    return {"float32_macs_per_s": per_s, "float64_macs_per_s": per_s / 2, "how": how}


def refiner_macs(refiner) -> dict[str, float]:
    """Multiply-adds per full-resolution pixel of a refiner's single pass, in two parts:
    ``frame``, what every pixel costs whatever it computes (the stem, the context convolutions at
    their pooled resolution, 1 / window^2, and the head's spatial filter), and ``per_pixel``, the
    1x1 layers that :class:`~kstereo.models.FusedRefiner` runs on the pixels it is asked for;
    ``regression``: the part of ``per_pixel`` that the pixels computed only for the outlier
    head's reach skip.

    Example:
        >>> from kstereo.models import BayesianRefiner
        >>> macs = refiner_macs(BayesianRefiner())
        >>> macs["frame"] + macs["per_pixel"] == refiner_macs_per_pixel(BayesianRefiner())
        True
        >>> 0 < macs["regression"] < macs["per_pixel"]
        True
    """
    from torch import nn

    from kstereo.layers import VariationalConv1x1

    windows = dict(zip(refiner.context.level_convs, refiner.context.windows, strict=True))
    frame_convs = {refiner.stem[0], *windows}
    if refiner.outlier is not None:
        frame_convs |= {refiner.head.horizontal, refiner.head.vertical}
    regression = set(refiner.regression.modules())
    out = {"frame": 0.0, "per_pixel": 0.0, "regression": 0.0}
    for module in refiner.modules():
        if isinstance(module, VariationalConv1x1):
            macs, part = module.weight_mu.numel(), "per_pixel"
        elif isinstance(module, nn.Conv2d):
            macs = module.weight.numel() / windows.get(module, 1) ** 2
            part = "frame" if module in frame_convs else "per_pixel"
        else:
            continue
        out[part] += macs
        if module in regression:
            out["regression"] += macs
    return out


def refiner_macs_per_pixel(refiner) -> float:
    """Multiply-adds per full-resolution pixel of a refiner's single pass: every convolution's
    weights, the context convolutions at their pooled resolution (1 / window^2)."""
    macs = refiner_macs(refiner)
    return macs["frame"] + macs["per_pixel"]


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
