"""``python -m kstereo.benchmark matching|refiner|pipeline``: timings beside OpenCV in the same run.

Matcher at 640x480, 160 disparities, 2 threads, median of repeated runs, on a rendered
active-stereo pair, with OpenCV StereoSGBM (3-way) and StereoBM as peers. Also prints the
share of pixels where the coarse-to-fine result equals a full search. ``pipeline``: every
stage beside its arithmetic bound on this CPU, and frames/s of ``StereoPipeline.stream``.
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("matching", "refiner", "pipeline"))
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--compile", action="store_true", help="also time torch.compile (slow to compile on a CPU)")
    args = parser.parse_args(argv)
    from kstereo.benchmarks import bench_matching, bench_refiner

    if args.what == "pipeline":
        _print_pipeline(args.repeats, args.threads)
        return 0
    if args.what == "refiner":
        out = bench_refiner(args.repeats, args.threads, args.compile)
        peer = out["ms"].get("OpenCV StereoSGBM 3-way")
        print(f"| 640x480, {args.threads} threads | median ms | ratio to SGBM-3way |")
        print("|---|---|---|")
        for name, value in out["ms"].items():
            print(f"| {name} | {value:.1f} | {f'{value / peer:.2f}' if peer else 'n/a'} |")
        print("\n| peak resident memory added | MB |\n|---|---|")
        for name, value in out["peak_rss_mb"].items():
            print(f"| {name} | {value:.1f} |")
        return 0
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
        f"{100 * out['agreement_with_full_search']:.1f}% of pixels; where the full search is within 1 px of the "
        f"ground truth (visible, lit): {100 * out['agreement_where_full_search_correct']:.1f}%"
    )
    return 0


def _print_pipeline(repeats: int, threads: int) -> None:
    from kstereo.benchmarks.pipeline import REFINER_CANDIDATES, bench_pipeline

    out = bench_pipeline(repeats, threads)
    peer = out["ms"].get("OpenCV StereoSGBM 3-way")
    bounds, shares = out["bounds"], out["shares"]
    print(f"CPU: {out['cpu']}")
    print(f"peak it assumes: {out['peak']['how']} = {out['peak']['float32_macs_per_s'] / 1e9:.1f} GMAC/s float32\n")
    print(f"| stage (640x480, 160 disparities, threads: {threads}) | median ms | ratio to SGBM-3way | bound ms |")
    print("|---|---|---|---|")
    for name, value in out["ms"].items():
        key = next((k for k in bounds if name.startswith(k)), None)
        bound = f"{bounds[key][1]:.1f} ({bounds[key][0]}, x{value / bounds[key][1]:.2f})" if key else ""
        print(f"| {name} | {value:.1f} | {f'{value / peer:.2f}' if peer else 'n/a'} | {bound} |")
    print(
        f"\n{REFINER_CANDIDATES}: {100 * shares['candidates']:.1f}% of the pixels are candidates, "
        f"{100 * shares['computed']:.1f}% computed (with the outlier head's reach); the per-pixel layers on "
        f"them (the candidates' time less the frame's part): {shares['per_pixel_macs_per_s'] / 1e9:.1f} GMAC/s, "
        f"{100 * shares['per_pixel_share_of_peak']:.0f}% of the peak"
    )
    for name, fps in out["fps"].items():
        print(f"{name}: {fps:.2f} frames/s over {out['frames']} frames")


if __name__ == "__main__":
    sys.exit(main())
