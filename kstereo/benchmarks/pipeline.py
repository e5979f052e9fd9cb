"""The pipeline at 640x480, 160 disparities, stage by stage, each beside its arithmetic bound,
with OpenCV SGBM-3way timed in the same rounds (:func:`~kstereo.benchmarks.timing.interleaved_ms`)
and the streamed throughput. It calls :func:`~kstereo.core.memory.reuse_freed_memory` first, as
the command lines do."""

from __future__ import annotations

import time

from kstereo.benchmarks.roofline import (
    cpu_description,
    cpu_peak,
    full_search_ops_per_pixel,
    matcher_ops_per_pixel,
    refiner_macs,
)
from kstereo.benchmarks.timing import interleaved_ms, opencv_calls, set_threads

__all__ = ["bench_pipeline"]

REFINER_ALL = "refiner (FusedRefiner), every pixel"
REFINER_CANDIDATES = "refiner (FusedRefiner), the candidates"
REFINER_FRAME = "refiner (FusedRefiner), no pixel: the frame's part"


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
    repeats: int = 9, threads: int = 2, height: int = 480, width: int = 640, max_disparity: int = 160, frames: int = 20
) -> dict:
    """Per-stage medians (ms), each stage's bound (ms), the candidates' shares, SGBM-3way and
    frames/s over ``frames`` pairs."""
    import torch

    from kstereo.core.memory import reuse_freed_memory
    from kstereo.data.render import RenderConfig, render_scene
    from kstereo.inference import StereoPipeline

    set_threads(threads)
    reuse_freed_memory()
    scene = render_scene(
        2_500_000, RenderConfig(height=height, width=width, max_disparity=min(150.0, max_disparity - 10.0))
    )
    left, right = scene["left"][None], scene["right"][None]
    pipe = StereoPipeline.from_pretrained(max_disparity)
    with torch.no_grad():
        calls, shares = _stage_calls(pipe, left, right)
        calls.update(opencv_calls(left, right, threads, max_disparity))
        ms = interleaved_ms(calls, repeats)
        pairs = [(left, torch.roll(right, k % 3 - 1, dims=-2)) for k in range(frames)]
        fps = {
            "frame by frame": _stream_fps(pipe, pairs, False),
            "StereoPipeline.stream": _stream_fps(pipe, pairs, True),
        }
    peak = cpu_peak(threads)
    bounds = _bounds(pipe, width, height * width, shares, peak)
    # the per-pixel layers' own rate: the candidates' time less the frame's part
    per_pixel = height * width * computed_macs(refiner_macs(pipe.refiner), shares)
    spent = (ms[REFINER_CANDIDATES] - ms[REFINER_FRAME]) / 1000
    rate = per_pixel / spent if spent > 0 else float("nan")
    shares["per_pixel_macs_per_s"], shares["per_pixel_share_of_peak"] = rate, rate / peak["float32_macs_per_s"]
    return {
        "ms": ms,
        "bounds": bounds,
        "peak": peak,
        "cpu": cpu_description(),
        "shares": shares,
        "fps": fps,
        "frames": frames,
    }


def _stage_calls(pipe, left, right) -> tuple[dict, dict[str, float]]:
    """Each stage of ``pipe`` on one pair as a call to time, the opt-in propagation, and the
    pipeline end to end three ways; with the shares of the frame that are candidates and that
    the refiner computes (the candidates and the outlier head's reach around them)."""
    import torch

    from kstereo.inference import Selection, StereoPipeline
    from kstereo.matching.cues import cue_channels
    from kstereo.matching.propagation import propagate_match
    from kstereo.matching.verification import full_search_margin, verification_range
    from kstereo.models import FusedRefiner

    matcher, refiner = pipe.matcher, pipe.refiner
    checked = verification_range(matcher.max_disparity, left.shape[-1])  # past the range: nearer surfaces
    match, extras = matcher.match_with_statistics(left, right)
    cues = cue_channels(*extras, match.disparity, matcher.radius, matcher.levels)
    inputs = (*match, cues) if refiner.cue_channels else tuple(match)
    stage = pipe.match(left, right)
    candidates = pipe.candidates(stage)
    fused = FusedRefiner(refiner)
    everywhere = StereoPipeline.from_pretrained(matcher.max_disparity, candidates_only=False)
    unchecked = StereoPipeline.from_pretrained(matcher.max_disparity, Selection(min_full_search_margin=None))
    calls = {
        "matcher (coarse-to-fine search, V^t, chi, window moments)": lambda: matcher.match_with_statistics(left, right),
        f"confidence cues (6 channels; the refiner reads {refiner.cue_channels})": lambda: cue_channels(
            *extras, match.disparity, matcher.radius, matcher.levels
        ),
        REFINER_ALL: lambda: fused(*inputs),
        REFINER_CANDIDATES: lambda: fused(*inputs, mask=candidates),
        REFINER_FRAME: lambda: fused(*inputs, mask=torch.zeros_like(candidates)),
        "full-search verification (every disparity at full resolution)": lambda: full_search_margin(
            left, right, match.disparity, checked, matcher.window
        ),
        "hypothesis propagation, 3 rounds (opt-in, not in the pipeline's default)": lambda: propagate_match(
            matcher, left, right, match, cues
        ),
        "StereoPipeline, end to end (refines the candidates: the default)": lambda: pipe(left, right),
        "StereoPipeline refining every pixel": lambda: everywhere(left, right),
        "StereoPipeline without the full-search check": lambda: unchecked(left, right),
    }
    computed = fused.computed(candidates, match.disparity)
    shares = {"candidates": float(candidates.float().mean()), "computed": float(computed.float().mean())}
    return calls, shares


def computed_macs(macs: dict[str, float], shares: dict[str, float]) -> float:
    """Per-pixel multiply-adds a masked call computes per frame pixel: every layer on the
    ``candidates`` share, the outlier branch alone on the rest of the ``computed`` share (the
    head's reach, which skips the regression).

    Example:
        >>> computed_macs({"per_pixel": 100.0, "regression": 30.0}, {"candidates": 0.5, "computed": 0.75})
        67.5
    """
    reach = shares["computed"] - shares["candidates"]
    return shares["candidates"] * macs["per_pixel"] + reach * (macs["per_pixel"] - macs["regression"])


def _bounds(pipe, width: int, pixels: int, shares: dict, peak: dict) -> dict[str, tuple[str, float]]:
    """Each stage's arithmetic (ops or MACs a pixel) and the time it takes at ``peak`` (ms) for
    ``pixels`` pixels: the matcher, the refiner on every pixel and on the candidates (with the
    ``shares`` computed), and the full-search check."""
    from kstereo.matching.verification import verification_range

    matcher = pipe.matcher
    matcher_ops = matcher_ops_per_pixel(matcher)
    full_ops = full_search_ops_per_pixel(verification_range(matcher.max_disparity, width), matcher.window)
    macs = refiner_macs(pipe.refiner)
    every, some = macs["frame"] + macs["per_pixel"], macs["frame"] + computed_macs(macs, shares)
    f32, f64 = peak["float32_macs_per_s"], peak["float64_macs_per_s"]
    return {
        "matcher": (f"{matcher_ops:.0f} float64 ops/px", 1000 * matcher_ops * pixels / f64),
        REFINER_ALL: (f"{every:.0f} float32 MACs/px", 1000 * every * pixels / f32),
        REFINER_CANDIDATES: (f"{some:.0f} float32 MACs/px of the frame", 1000 * some * pixels / f32),
        REFINER_FRAME: (f"{macs['frame']:.0f} float32 MACs/px", 1000 * macs["frame"] * pixels / f32),
        "full-search": (f"{full_ops:.0f} float32 ops/px", 1000 * full_ops * pixels / f32),
    }
