"""Speed and memory benchmarks, each beside OpenCV's peers in the same run
(``python -m kstereo.benchmark matching|refiner``)."""

from kstereo.benchmarks.matching import bench_matching
from kstereo.benchmarks.refiner import bench_refiner

__all__ = ["bench_matching", "bench_refiner"]
