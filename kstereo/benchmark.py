"""``python -m kstereo.benchmark matching|refiner``: timings beside OpenCV in the same run.

Matcher at 640x480, 160 disparities, 2 threads, median of repeated runs, on a rendered
active-stereo pair, with OpenCV StereoSGBM (3-way) and StereoBM as peers. Also prints the
share of pixels where the coarse-to-fine result equals a full search.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path


def _median_ms(fn, repeats: int) -> float:
    fn()  # warm-up (numba compilation, caches)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


def _opencv_rows(left, right, threads: int, repeats: int, max_disparity: int = 160) -> dict[str, float]:
    """OpenCV StereoSGBM (3-way) and StereoBM times on the same pair: the peers (empty without OpenCV)."""
    from kstereo.evaluation import opencv_sgbm, to_uint8

    sgbm = opencv_sgbm(max_disparity)  # the same peer whose accuracy the evaluation reports
    if sgbm is None:
        return {}
    import cv2

    cv2.setNumThreads(threads)
    l8, r8 = to_uint8(left), to_uint8(right)
    bm = cv2.StereoBM_create(sgbm.getNumDisparities(), 7)
    return {
        "OpenCV StereoSGBM 3-way": _median_ms(lambda: sgbm.compute(l8, r8), repeats),
        "OpenCV StereoBM": _median_ms(lambda: bm.compute(l8, r8), repeats),
    }


def bench_matching(
    repeats: int = 7, threads: int = 2, height: int = 480, width: int = 640, max_disparity: int = 160
) -> dict:
    import torch

    from kstereo.data.render import RenderConfig, render_scene
    from kstereo.matching import HierarchicalZNCCMatcher, zncc_cost_volume

    torch.set_num_threads(threads)
    try:
        import numba

        numba.set_num_threads(threads)
    except ImportError:
        pass
    # scene content inside the searched range (the default 160 leaves the renderer's 20-150 px)
    scene = render_scene(
        2_500_000, RenderConfig(height=height, width=width, max_disparity=min(150.0, max_disparity - 10.0))
    )
    left, right = scene["left"][None], scene["right"][None]
    matcher = HierarchicalZNCCMatcher(max_disparity, window=7, levels=3, radius=3)
    rows = {"kstereo HierarchicalZNCCMatcher (numba)": _median_ms(lambda: matcher(left, right), repeats)}
    rows.update(_opencv_rows(left, right, threads, repeats, max_disparity))
    result = matcher(left, right)
    full = zncc_cost_volume(left, right, max_disparity, 7).argmax(1, keepdim=True).float()
    known = torch.isfinite(scene["disparity"][None]) & (torch.arange(width).view(1, 1, 1, -1) >= max_disparity)
    gt = scene["disparity"][None]
    agree = float((result.disparity == full)[known].float().mean())
    # where the full search itself is right (textured, visible, lit): the coarse-to-fine must match it
    correct = known & ((full - gt).abs() <= 1) & ~scene["occlusion"][None] & ~scene["shadow"][None]
    agree_correct = float((result.disparity == full)[correct].float().mean())
    return {"ms": rows, "agreement_with_full_search": agree, "agreement_where_full_search_correct": agree_correct}


def _peak_rss_mb(code: str) -> float:
    """Peak resident memory (MB) a fresh interpreter adds by running ``code`` after its imports."""
    import subprocess
    import sys

    probe = (
        "import torch, kstereo.pipeline\n"
        "from kstereo.models import BayesianRefiner, FusedRefiner\n"
        "from kstereo.pipeline import refine_tiled\n"
        "torch.set_num_threads(2)\n"
        "m = BayesianRefiner().eval()\n"
        "FusedRefiner(m)(torch.zeros(1, 1, 16, 16), torch.zeros(1, 7, 16, 16), torch.ones(1, 7, 16, 16))  # warm\n"
        "with torch.no_grad(): m(torch.zeros(1, 1, 16, 16), torch.zeros(1, 7, 16, 16), torch.ones(1, 7, 16, 16))\n"
        "d = torch.full((1, 1, 480, 640), 50.0); v = torch.rand(1, 7, 480, 640); s = torch.ones(1, 7, 480, 640)\n"
        "def rss(key):\n"
        "    return next(int(l.split()[1]) for l in open('/proc/self/status') if l.startswith(key))\n"
        "open('/proc/self/clear_refs', 'w').write('5')  # reset the peak (VmHWM) to the current size\n"
        "before = rss('VmRSS:')\n"
        f"{code}\n"
        "print((rss('VmHWM:') - before) / 1024)\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def bench_refiner(repeats: int = 5, threads: int = 2, compile_model: bool = False) -> dict:
    """Refiner alone and matcher + refiner at 640x480 (single pass, no gradient)."""
    import torch

    from kstereo.data.render import RenderConfig, render_scene
    from kstereo.matching import HierarchicalZNCCMatcher
    from kstereo.models import BayesianRefiner, FusedRefiner
    from kstereo.pipeline import StereoPipeline, refine_tiled

    torch.set_num_threads(threads)
    scene = render_scene(2_500_000, RenderConfig())
    left, right = scene["left"][None], scene["right"][None]
    matcher = HierarchicalZNCCMatcher(160, window=7, levels=3, radius=3)
    model = BayesianRefiner().eval()
    match = matcher(left, right)
    inputs = (match.disparity, match.cost_volume, match.support)
    rows = _opencv_rows(left, right, threads, repeats)
    with torch.no_grad():
        rows["refiner (eager)"] = _median_ms(lambda: model(*inputs), repeats)
        cl_inputs = tuple(t.contiguous(memory_format=torch.channels_last) for t in inputs)
        cl_model = BayesianRefiner().eval().to(memory_format=torch.channels_last)
        cl_model.load_state_dict(model.state_dict())
        rows["refiner (channels-last)"] = _median_ms(lambda: cl_model(*cl_inputs), repeats)
        fused = FusedRefiner(model)
        rows["refiner (fused: FusedRefiner)"] = _median_ms(lambda: fused(*inputs), repeats)
        rows["refiner (tiles of 128, layer by layer)"] = _median_ms(
            lambda: refine_tiled(model, *inputs, 128, fused=False), repeats
        )
        rows["refiner (tiles of 128, fused)"] = _median_ms(lambda: refine_tiled(model, *inputs, 128), repeats)
        rows["matcher + refiner (eager)"] = _median_ms(lambda: model(*matcher(left, right)), repeats)
        rows["matcher + refiner (fused)"] = _median_ms(lambda: fused(*matcher(left, right)), repeats)
        pipeline = StereoPipeline(model, 160, levels=3)
        rows["StereoPipeline, end to end"] = _median_ms(lambda: pipeline(left, right), repeats)
        # last: ONNX Runtime's and inductor's thread pools stay alive and would slow later rows
        if compile_model:
            try:
                compiled = torch.compile(model)
                rows["refiner (torch.compile, inductor)"] = _median_ms(lambda: compiled(*inputs), repeats)
            except Exception as err:  # noqa: BLE001 - report, do not fail the benchmark
                rows[f"refiner (torch.compile failed: {type(err).__name__})"] = float("nan")
        try:
            import tempfile

            import onnxruntime as ort

            from kstereo.export import export_onnx

            path = export_onnx(model, Path(tempfile.mkdtemp()) / "refiner.onnx")
            options = ort.SessionOptions()
            options.intra_op_num_threads = threads
            session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
            feed = {"d_raw": inputs[0].numpy(), "cost_volume": inputs[1].numpy(), "support": inputs[2].numpy()}
            rows["refiner (ONNX Runtime)"] = _median_ms(lambda: session.run(None, feed), repeats)
        except ImportError:
            pass
    memory = {
        "one 640x480 frame, layer by layer": _peak_rss_mb("with torch.no_grad(): m(d, v, s)"),
        "one 640x480 frame, fused": _peak_rss_mb("FusedRefiner(m)(d, v, s)"),
        "tiles of 128, layer by layer": _peak_rss_mb("refine_tiled(m, d, v, s, 128, fused=False)"),
        "tiles of 128, fused": _peak_rss_mb("refine_tiled(m, d, v, s, 128)"),
    }
    return {"ms": rows, "peak_rss_mb": memory}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("matching", "refiner"))
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--compile", action="store_true", help="also time torch.compile (slow to compile on a CPU)")
    args = parser.parse_args(argv)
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


if __name__ == "__main__":
    sys.exit(main())
