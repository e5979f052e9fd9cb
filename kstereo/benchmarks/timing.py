"""Timing and memory probes shared by the benchmarks, and OpenCV's peers timed in the same run."""

from __future__ import annotations

import statistics
import time

__all__ = ["interleaved_ms", "median_ms", "opencv_calls", "opencv_rows", "peak_rss_mb", "set_threads"]


def set_threads(threads: int) -> None:
    """Use ``threads`` threads in torch and numba (the benchmarks compare at a fixed count)."""
    import torch

    torch.set_num_threads(threads)
    try:
        import numba

        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))  # NUMBA_NUM_THREADS caps it
    except ImportError:
        pass


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up (numba compilation, caches)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


def interleaved_ms(calls: dict, repeats: int) -> dict[str, float]:
    """Median ms of each call, timed in turn, round after round (``repeats`` rounds after one
    warm-up round): a spell of a slower machine (a shared VM's neighbours, the clock) then
    falls on every call alike, and their ratios hold where separate medians would drift.

    Example:
        >>> sorted(interleaved_ms({"a": lambda: None, "b": lambda: sum(range(100))}, 3))
        ['a', 'b']
    """
    times: dict[str, list[float]] = {name: [] for name in calls}
    for round_ in range(repeats + 1):
        for name, fn in calls.items():
            start = time.perf_counter()
            fn()
            if round_:  # the first round warms up (numba compilation, caches)
                times[name].append(time.perf_counter() - start)
    return {name: 1000 * statistics.median(t) for name, t in times.items()}


def opencv_calls(left, right, threads: int, max_disparity: int = 160) -> dict:
    """OpenCV StereoSGBM (3-way) and StereoBM on the same pair, as calls to time: the peers
    (empty without OpenCV). SGBM is the peer whose accuracy the evaluation reports."""
    from kstereo.evaluation.baselines import opencv_sgbm, to_uint8

    sgbm = opencv_sgbm(max_disparity)
    if sgbm is None:
        return {}
    import cv2

    cv2.setNumThreads(threads)
    l8, r8 = to_uint8(left), to_uint8(right)
    bm = cv2.StereoBM_create(sgbm.getNumDisparities(), 7)
    return {"OpenCV StereoSGBM 3-way": lambda: sgbm.compute(l8, r8), "OpenCV StereoBM": lambda: bm.compute(l8, r8)}


def opencv_rows(left, right, threads: int, repeats: int, max_disparity: int = 160) -> dict[str, float]:
    """Median ms of :func:`opencv_calls` (empty without OpenCV)."""
    return {name: median_ms(fn, repeats) for name, fn in opencv_calls(left, right, threads, max_disparity).items()}


def peak_rss_mb(code: str) -> float:
    """Peak resident memory (MB) a fresh interpreter adds by running ``code`` after its imports."""
    import subprocess
    import sys

    probe = (
        "import torch, kstereo.inference\n"
        "from kstereo.models import BayesianRefiner, FusedRefiner\n"
        "from kstereo.inference import refine_tiled\n"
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
