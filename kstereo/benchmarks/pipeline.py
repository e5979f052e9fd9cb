"""The pipeline at 640x480, 160 disparities, stage by stage, each beside its arithmetic bound,
with OpenCV SGBM-3way in the same run and the streamed throughput; end to end also after
:func:`~kstereo.core.memory.reuse_freed_memory`, which ``python -m kstereo.benchmark`` has not
called before (the streams run after it)."""

from __future__ import annotations

import time

from kstereo.benchmarks.roofline import (
    cpu_peak,
    full_search_ops_per_pixel,
    matcher_ops_per_pixel,
    refiner_macs_per_pixel,
)
from kstereo.benchmarks.timing import median_ms, opencv_rows, set_threads

__all__ = ["bench_pipeline"]


def _stream_fps(pipe, frames: list, overlap: bool) -> float:
    start = time.perf_counter()
    if overlap:
        for _ in pipe.stream(frames):
            pass
    else:
        for left, right in frames:
            pipe(left, right)
    return len(frames) / (time.perf_counter() - start)


def bench_pipeline(
    repeats: int = 7, threads: int = 2, height: int = 480, width: int = 640, max_disparity: int = 160, frames: int = 20
) -> dict:
    """Per-stage medians (ms), each stage's bound (ms), SGBM-3way and frames/s over ``frames`` pairs."""
    import torch

    from kstereo.core.memory import freed_memory_reused, reuse_freed_memory
    from kstereo.data.render import RenderConfig, render_scene
    from kstereo.inference import Selection, StereoPipeline
    from kstereo.matching.verification import verification_range

    set_threads(threads)
    scene = render_scene(
        2_500_000, RenderConfig(height=height, width=width, max_disparity=min(150.0, max_disparity - 10.0))
    )
    left, right = scene["left"][None], scene["right"][None]
    pipe = StereoPipeline.from_pretrained(max_disparity)
    unchecked = StereoPipeline.from_pretrained(max_disparity, Selection(min_full_search_margin=None))
    checked = verification_range(max_disparity, width)  # the pipeline's check searches past the range
    with torch.no_grad():
        ms = _stage_ms(pipe, unchecked, left, right, checked, repeats)
        # glibc then keeps the blocks a frame frees for the next one (the CLIs do this); the rows
        # above had glibc's defaults unless this process had already asked for it
        if not freed_memory_reused() and reuse_freed_memory():
            ms["StereoPipeline, end to end, after reuse_freed_memory()"] = median_ms(lambda: pipe(left, right), repeats)
            ms["StereoPipeline without the full-search check, after reuse_freed_memory()"] = median_ms(
                lambda: unchecked(left, right), repeats
            )
        ms.update(opencv_rows(left, right, threads, repeats, max_disparity))
        pairs = [(left, torch.roll(right, k % 3 - 1, dims=-2)) for k in range(frames)]
        fps = {
            "frame by frame": _stream_fps(pipe, pairs, False),
            "StereoPipeline.stream": _stream_fps(pipe, pairs, True),
        }
    peak = cpu_peak(threads)
    bounds = _bounds(pipe.matcher, pipe.refiner, checked, height * width, peak)
    return {"ms": ms, "bounds": bounds, "peak": peak, "fps": fps, "frames": frames}


def _stage_ms(pipe, unchecked, left, right, checked: int, repeats: int) -> dict[str, float]:
    """Median ms of each stage of ``pipe`` on one pair (the full-search check over ``checked``
    disparities), of the opt-in propagation, and of ``pipe`` and ``unchecked`` end to end."""
    from kstereo.matching.cues import cue_channels
    from kstereo.matching.propagation import propagate_match
    from kstereo.matching.verification import full_search_margin
    from kstereo.models import FusedRefiner

    matcher, refiner = pipe.matcher, pipe.refiner
    match, extras = matcher.match_with_statistics(left, right)
    cues = cue_channels(*extras, match.disparity, matcher.radius, matcher.levels)
    inputs = (*match, cues) if refiner.cue_channels else tuple(match)
    fused = FusedRefiner(refiner)
    return {
        "matcher (coarse-to-fine search, V^t, chi, window moments)": median_ms(
            lambda: matcher.match_with_statistics(left, right), repeats
        ),
        f"confidence cues (6 channels; the refiner reads {refiner.cue_channels})": median_ms(
            lambda: cue_channels(*extras, match.disparity, matcher.radius, matcher.levels), repeats
        ),
        "refiner (FusedRefiner)": median_ms(lambda: fused(*inputs), repeats),
        "full-search verification (every disparity at full resolution)": median_ms(
            lambda: full_search_margin(left, right, match.disparity, checked, matcher.window), repeats
        ),
        "hypothesis propagation, 3 rounds (opt-in, not in the pipeline's default)": median_ms(
            lambda: propagate_match(matcher, left, right, match, cues), repeats
        ),
        "StereoPipeline, end to end": median_ms(lambda: pipe(left, right), repeats),
        "StereoPipeline without the full-search check": median_ms(lambda: unchecked(left, right), repeats),
    }


def _bounds(matcher, refiner, checked: int, pixels: int, peak: dict) -> dict[str, tuple[str, float]]:
    """Each stage's arithmetic (ops or MACs a pixel) and the time it takes at ``peak`` (ms) for
    ``pixels`` pixels: the matcher, the refiner and the full-search check over ``checked``
    disparities."""
    matcher_ops = matcher_ops_per_pixel(matcher)
    full_ops = full_search_ops_per_pixel(checked, matcher.window)
    refiner_macs = refiner_macs_per_pixel(refiner)
    return {
        "matcher": (f"{matcher_ops:.0f} float64 ops/px", 1000 * matcher_ops * pixels / peak["float64_macs_per_s"]),
        "refiner": (f"{refiner_macs:.0f} float32 MACs/px", 1000 * refiner_macs * pixels / peak["float32_macs_per_s"]),
        "full-search": (f"{full_ops:.0f} float32 ops/px", 1000 * full_ops * pixels / peak["float32_macs_per_s"]),
    }
