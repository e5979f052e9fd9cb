"""Timing and memory probes shared by the benchmarks, and OpenCV's peers timed in the same run."""

from __future__ import annotations

import statistics
import time

__all__ = ["median_ms", "opencv_rows", "peak_rss_mb", "set_threads"]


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


def opencv_rows(left, right, threads: int, repeats: int, max_disparity: int = 160) -> dict[str, float]:
    """OpenCV StereoSGBM (3-way) and StereoBM times on the same pair: the peers (empty without OpenCV)."""
    from kstereo.evaluation.baselines import opencv_sgbm, to_uint8

    sgbm = opencv_sgbm(max_disparity)  # the same peer whose accuracy the evaluation reports
    if sgbm is None:
        return {}
    import cv2

    cv2.setNumThreads(threads)
    l8, r8 = to_uint8(left), to_uint8(right)
    bm = cv2.StereoBM_create(sgbm.getNumDisparities(), 7)
    return {
        "OpenCV StereoSGBM 3-way": median_ms(lambda: sgbm.compute(l8, r8), repeats),
        "OpenCV StereoBM": median_ms(lambda: bm.compute(l8, r8), repeats),
    }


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
