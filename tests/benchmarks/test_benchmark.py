"""The benchmark entry point runs and reports every row (its figures live in docs/results)."""

import math

import pytest

from kstereo.benchmark import main
from kstereo.benchmarks import bench_matching


@pytest.mark.slow  # the matching benchmark: every matcher path beside SGBM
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


@pytest.mark.slow  # the whole pipeline benchmark: every stage, SGBM, streams
def test_pipeline_benchmark_small():
    from kstereo.benchmarks import bench_pipeline, cpu_peak
    from kstereo.core.memory import freed_memory_reused, reuse_freed_memory

    already = freed_memory_reused()  # another test of this process may have asked for it
    out = bench_pipeline(repeats=1, height=96, width=128, max_disparity=40, frames=3)
    assert "OpenCV StereoSGBM 3-way" in out["ms"] and "StereoPipeline, end to end" in out["ms"]
    assert all(math.isfinite(v) and v > 0 for v in out["ms"].values()), out["ms"]
    assert set(out["fps"]) == {"frame by frame", "StereoPipeline.stream"} and all(v > 0 for v in out["fps"].values())
    from kstereo.benchmarks.roofline import refiner_macs_per_pixel
    from kstereo.inference import pretrained

    label, refiner_ms = out["bounds"]["refiner"]
    macs = refiner_macs_per_pixel(pretrained())  # the shipped refiners: 16.7k-18k multiply-adds a pixel
    assert label == f"{macs:.0f} float32 MACs/px" and 10_000 < macs < 30_000
    # the bound is that work over the CPU's peak
    assert refiner_ms == pytest.approx(1000 * macs * 96 * 128 / cpu_peak(2)["float32_macs_per_s"])
    assert cpu_peak(1)["float32_macs_per_s"] >= 4 * 1e8  # at least 4 lanes at 100 MHz
    # the default's full-search check, and the pipeline without it, beside the other stages
    assert {
        "full-search verification (every disparity at full resolution)",
        "StereoPipeline without the full-search check",
    } <= set(out["ms"])
    assert out["bounds"]["full-search"][0] == f"{51 * (2 + 7 + 6)} float32 ops/px"  # 0..50: past the range
    # end to end again once freed memory is reused, where the C library allows it and the
    # process had not asked for it before
    after = {"StereoPipeline, end to end, after reuse_freed_memory()"}
    assert (after <= set(out["ms"])) == (not already and reuse_freed_memory())


def test_roofline_counts():
    from kstereo.benchmarks.roofline import matcher_ops_per_pixel, refiner_macs_per_pixel
    from kstereo.matching import HierarchicalZNCCMatcher
    from kstereo.models import BayesianRefiner

    tiny = BayesianRefiner(radius=1, outlier_branch=False, stem_channels=2, context_channels=1, context_windows=(2,),
                           regression_channels=(2, 2), hardswish_channels=(2,), variational_regression=1)  # fmt: skip
    # stem 3x3 from 2*3+2 inputs to 2; context 6 -> 1 at 1/4 the pixels; 3 -> 2 -> 2; 2 -> 2 -> 1
    assert refiner_macs_per_pixel(tiny) == 8 * 9 * 2 + 6 / 4 + 3 * 2 + 2 * 2 + 2 * 2 + 2
    # one level, full search of 9 lanes: 2 x 5 operations per lane
    assert matcher_ops_per_pixel(HierarchicalZNCCMatcher(8, window=5, levels=1)) == 9 * 10
