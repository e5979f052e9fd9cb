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
    from kstereo.benchmarks.pipeline import REFINER_ALL, REFINER_CANDIDATES
    from kstereo.benchmarks.roofline import refiner_macs
    from kstereo.inference import pretrained

    out = bench_pipeline(repeats=1, height=96, width=128, max_disparity=40, frames=3)
    default = "StereoPipeline, end to end (refines the candidates: the default)"
    assert {"OpenCV StereoSGBM 3-way", default, "StereoPipeline refining every pixel", REFINER_CANDIDATES} <= set(
        out["ms"]
    )
    assert all(math.isfinite(v) and v > 0 for v in out["ms"].values()), out["ms"]
    assert set(out["fps"]) == {"frame by frame", "StereoPipeline.stream"} and all(v > 0 for v in out["fps"].values())
    assert "family" in out["cpu"] and "FMA" in out["cpu"]
    macs = refiner_macs(pretrained())  # the shipped refiner: 18k multiply-adds a pixel
    every = macs["frame"] + macs["per_pixel"]
    label, refiner_ms = out["bounds"][REFINER_ALL]
    assert label == f"{every:.0f} float32 MACs/px" and 10_000 < every < 30_000
    # the bound is that work over the CPU's peak; on the candidates, the frame's part, the
    # per-pixel part on the candidates and the outlier branch alone on the head's reach
    assert refiner_ms == pytest.approx(1000 * every * 96 * 128 / cpu_peak(2)["float32_macs_per_s"])
    share = out["shares"]["computed"]
    assert 0 <= out["shares"]["candidates"] <= share <= 1
    candidates = out["shares"]["candidates"]
    some = (
        macs["frame"] + candidates * macs["per_pixel"] + (share - candidates) * (macs["per_pixel"] - macs["regression"])
    )
    assert out["bounds"][REFINER_CANDIDATES][1] == pytest.approx(
        1000 * some * 96 * 128 / cpu_peak(2)["float32_macs_per_s"]
    )
    assert cpu_peak(1)["float32_macs_per_s"] >= 4 * 1e8  # at least 4 lanes at 100 MHz
    assert {
        "full-search verification (every disparity at full resolution)",
        "StereoPipeline without the full-search check",
    } <= set(out["ms"])
    assert out["bounds"]["full-search"][0] == f"{51 * (2 + 7 + 6)} float32 ops/px"  # 0..50: past the range


def _fields(family: int, model: int, flags: str, vendor: str = "AuthenticAMD") -> dict[str, str]:
    return {"vendor_id": vendor, "cpu family": str(family), "model": str(model), "flags": flags, "model name": "x"}


def test_fma_width_of_each_core_generation():
    from kstereo.benchmarks.roofline import _amd_core, _fma_lanes

    avx2, avx512 = "fpu sse avx avx2 fma", "fpu sse avx avx2 fma avx512f"
    assert _amd_core(23, 1) == "Zen 1 / Zen+" and _fma_lanes(_fields(23, 1, avx2)) == 4  # 128-bit units
    assert _amd_core(23, 0x31) == "Zen 2" and _fma_lanes(_fields(23, 0x31, avx2)) == 8
    assert _amd_core(25, 1) == "Zen 3" and _fma_lanes(_fields(25, 1, avx2)) == 8
    assert _amd_core(25, 0x11) == "Zen 4" and _fma_lanes(_fields(25, 0x11, avx512)) == 8  # AVX-512 on 256 bits
    assert _fma_lanes(_fields(6, 85, avx512, "GenuineIntel")) == 16
    assert _fma_lanes(_fields(6, 85, "fpu sse", "GenuineIntel")) == 4


def test_zen1_peak_is_half_of_zen2s(monkeypatch):
    from kstereo.benchmarks import roofline

    for model, lanes in ((1, 4), (0x31, 8)):
        fields = {**_fields(23, model, "fpu sse avx avx2 fma"), "cpu MHz": "2000.0"}
        monkeypatch.setattr(roofline, "_cpuinfo", lambda f=fields: f)
        assert roofline.cpu_peak(2)["float32_macs_per_s"] == 2 * 2 * lanes * 2.0e9  # 32 GMAC/s on Zen 1
        text = roofline.cpu_description()
        assert f"{32 * lanes}-bit FMA units" in text and ("Zen 1" in text) == (model == 1)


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
