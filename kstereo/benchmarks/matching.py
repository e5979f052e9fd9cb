"""The matcher at 640x480, 160 disparities, beside OpenCV SGBM-3way and BM timed in the same rounds."""

from __future__ import annotations

from kstereo.benchmarks.timing import interleaved_ms, opencv_calls, set_threads

__all__ = ["bench_matching"]


def bench_matching(
    repeats: int = 7, threads: int = 2, height: int = 480, width: int = 640, max_disparity: int = 160
) -> dict:
    import torch

    from kstereo.data.render import RenderConfig, render_scene
    from kstereo.matching import HierarchicalZNCCMatcher, zncc_cost_volume

    set_threads(threads)
    # scene content inside the searched range (the default 160 leaves the renderer's 20-150 px)
    scene = render_scene(
        2_500_000, RenderConfig(height=height, width=width, max_disparity=min(150.0, max_disparity - 10.0))
    )
    left, right = scene["left"][None], scene["right"][None]
    matcher = HierarchicalZNCCMatcher(max_disparity, window=7, levels=3, radius=3)
    calls = {"kstereo HierarchicalZNCCMatcher (numba)": lambda: matcher(left, right)}
    rows = interleaved_ms({**calls, **opencv_calls(left, right, threads, max_disparity)}, repeats)
    result = matcher(left, right)
    full = zncc_cost_volume(left, right, max_disparity, 7).argmax(1, keepdim=True).float()
    known = torch.isfinite(scene["disparity"][None]) & (torch.arange(width).view(1, 1, 1, -1) >= max_disparity)
    gt = scene["disparity"][None]
    agree = float((result.disparity == full)[known].float().mean())
    # where the full search itself is right (textured, visible, lit): the coarse-to-fine must match it
    correct = known & ((full - gt).abs() <= 1) & ~scene["occlusion"][None] & ~scene["shadow"][None]
    agree_correct = float((result.disparity == full)[correct].float().mean())
    return {"ms": rows, "agreement_with_full_search": agree, "agreement_where_full_search_correct": agree_correct}
