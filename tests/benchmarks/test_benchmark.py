"""The benchmark entry point runs and reports every row (its figures live in docs/results)."""

import math

import pytest

from kstereo.benchmark import main
from kstereo.benchmarks import bench_matching


def test_matching_benchmark_small():
    out = bench_matching(repeats=1, height=96, width=128, max_disparity=40)
    assert out["ms"]["kstereo HierarchicalZNCCMatcher (numba)"] > 0
    assert "OpenCV StereoSGBM 3-way" in out["ms"]  # the peer in the same run (OpenCV is a dev dependency)
    assert 0 < out["agreement_where_full_search_correct"] <= 1


@pytest.mark.slow
def test_refiner_benchmark_prints_every_row(capsys):
    assert main(["refiner", "--repeats", "1"]) == 0
    cells = [line.split("|")[1:3] for line in capsys.readouterr().out.splitlines() if line.startswith("| ")]
    rows = {name.strip(): value.strip() for name, value in cells if value.strip() not in ("", "median ms", "MB")}
    for name in (
        "refiner (fused: FusedRefiner)",
        "StereoPipeline, end to end",
        "refiner (ONNX Runtime)",
        "tiles of 128, fused",
    ):
        assert name in rows, name
    assert all(math.isfinite(float(v)) and float(v) > 0 for v in rows.values()), rows
