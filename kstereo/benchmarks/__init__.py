"""Speed and memory benchmarks, each beside OpenCV's peers in the same run
(``python -m kstereo.benchmark matching|refiner|pipeline``)."""

from kstereo.benchmarks.matching import bench_matching
from kstereo.benchmarks.pipeline import bench_pipeline
from kstereo.benchmarks.refiner import bench_refiner
from kstereo.benchmarks.roofline import cpu_peak

__all__ = ["bench_matching", "bench_pipeline", "bench_refiner", "cpu_peak"]
