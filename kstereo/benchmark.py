"""``python -m kstereo.benchmark matching``: timings beside OpenCV in the same run.

Matcher at 640x480, 160 disparities, 2 threads, median of repeated runs, on a rendered
active-stereo pair, with OpenCV StereoSGBM (3-way) and StereoBM as peers. Also prints the
share of pixels where the coarse-to-fine result equals a full search.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time


def _median_ms(fn, repeats: int) -> float:
    fn()  # warm-up (numba compilation, caches)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


def bench_matching(
    repeats: int = 7, threads: int = 2, height: int = 480, width: int = 640, max_disparity: int = 160
) -> dict:
    import numpy as np
    import torch

    from kstereo.data.render import RenderConfig, render_scene
    from kstereo.matching import HierarchicalZNCCMatcher, zncc_cost_volume

    torch.set_num_threads(threads)
    try:
        import numba

        numba.set_num_threads(threads)
    except ImportError:
        pass
    scene = render_scene(2_500_000, RenderConfig(height=height, width=width))
    left, right = scene["left"][None], scene["right"][None]
    matcher = HierarchicalZNCCMatcher(max_disparity, window=7, levels=3, radius=3)
    rows = {"kstereo HierarchicalZNCCMatcher (numba)": _median_ms(lambda: matcher(left, right), repeats)}
    try:
        import cv2

        cv2.setNumThreads(threads)
        l8 = (left[0, 0].numpy() * 255).astype(np.uint8)
        r8 = (right[0, 0].numpy() * 255).astype(np.uint8)
        ndisp = int(np.ceil((max_disparity + 1) / 16) * 16)
        sgbm = cv2.StereoSGBM_create(0, ndisp, 5, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
        bm = cv2.StereoBM_create(ndisp, 7)
        rows["OpenCV StereoSGBM 3-way"] = _median_ms(lambda: sgbm.compute(l8, r8), repeats)
        rows["OpenCV StereoBM"] = _median_ms(lambda: bm.compute(l8, r8), repeats)
    except ImportError:
        pass
    result = matcher(left, right)
    full = zncc_cost_volume(left, right, max_disparity, 7).argmax(1, keepdim=True).float()
    known = torch.isfinite(scene["disparity"][None]) & (torch.arange(width).view(1, 1, 1, -1) >= max_disparity)
    agree = float((result.disparity == full)[known].float().mean())
    return {"ms": rows, "agreement_with_full_search": agree}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("matching",))
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    out = bench_matching(args.repeats, args.threads)
    ms = out["ms"]
    peer = ms.get("OpenCV StereoSGBM 3-way")
    print(f"| method (640x480, 160 disparities, {args.threads} threads) | median ms | ratio to SGBM-3way |")
    print("|---|---|---|")
    for name, value in ms.items():
        ratio = f"{value / peer:.2f}" if peer else "n/a"
        print(f"| {name} | {value:.1f} | {ratio} |")
    print(
        "\ncoarse-to-fine equals full search (x >= max disparity, valid GT): "
        f"{100 * out['agreement_with_full_search']:.1f}% of pixels"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
