"""The refiner alone and the pipeline at 640x480: every execution path, time and peak memory."""

from __future__ import annotations

from pathlib import Path

from kstereo.benchmarks.timing import median_ms, opencv_rows, peak_rss_mb, set_threads

__all__ = ["bench_refiner"]


def _onnx_rows(model, inputs: tuple, threads: int, repeats: int) -> dict[str, float]:
    """The refiner exported to ONNX and run by ONNX Runtime on ``threads`` threads (median ms);
    empty where onnx or onnxruntime is not installed."""
    import tempfile

    try:
        import onnxruntime as ort

        from kstereo.inference.onnx import export_onnx

        path = export_onnx(model, Path(tempfile.mkdtemp()) / "refiner.onnx")
    except ImportError:
        return {}
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    feed = {"d_raw": inputs[0].numpy(), "cost_volume": inputs[1].numpy(), "support": inputs[2].numpy()}
    return {"refiner (ONNX Runtime)": median_ms(lambda: session.run(None, feed), repeats)}


def bench_refiner(repeats: int = 5, threads: int = 2, compile_model: bool = False) -> dict:
    """Refiner alone and matcher + refiner at 640x480 (single pass, no gradient)."""
    import torch

    from kstereo.data.render import RenderConfig, render_scene
    from kstereo.inference import StereoPipeline, refine_tiled
    from kstereo.matching import HierarchicalZNCCMatcher
    from kstereo.models import BayesianRefiner, FusedRefiner

    set_threads(threads)
    scene = render_scene(2_500_000, RenderConfig())
    left, right = scene["left"][None], scene["right"][None]
    matcher = HierarchicalZNCCMatcher(160, window=7, levels=3, radius=3)
    model = BayesianRefiner().eval()
    match = matcher(left, right)
    inputs = (match.disparity, match.cost_volume, match.support)
    rows = opencv_rows(left, right, threads, repeats)
    with torch.no_grad():
        rows["refiner (eager)"] = median_ms(lambda: model(*inputs), repeats)
        cl_inputs = tuple(t.contiguous(memory_format=torch.channels_last) for t in inputs)
        cl_model = BayesianRefiner().eval().to(memory_format=torch.channels_last)
        cl_model.load_state_dict(model.state_dict())
        rows["refiner (channels-last)"] = median_ms(lambda: cl_model(*cl_inputs), repeats)
        fused = FusedRefiner(model)
        rows["refiner (fused: FusedRefiner)"] = median_ms(lambda: fused(*inputs), repeats)
        rows["refiner (tiles of 128, layer by layer)"] = median_ms(
            lambda: refine_tiled(model, *inputs, 128, fused=False), repeats
        )
        rows["refiner (tiles of 128, fused)"] = median_ms(lambda: refine_tiled(model, *inputs, 128), repeats)
        rows["matcher + refiner (eager)"] = median_ms(lambda: model(*matcher(left, right)), repeats)
        rows["matcher + refiner (fused)"] = median_ms(lambda: fused(*matcher(left, right)), repeats)
        pipeline = StereoPipeline(model, 160, levels=3)
        rows["StereoPipeline, end to end"] = median_ms(lambda: pipeline(left, right), repeats)
        # last: ONNX Runtime's and inductor's thread pools stay alive and would slow later rows
        if compile_model:
            try:
                compiled = torch.compile(model)
                rows["refiner (torch.compile, inductor)"] = median_ms(lambda: compiled(*inputs), repeats)
            except Exception as err:  # noqa: BLE001 - report, do not fail the benchmark
                rows[f"refiner (torch.compile failed: {type(err).__name__})"] = float("nan")
        rows.update(_onnx_rows(model, inputs, threads, repeats))
    memory = {
        "one 640x480 frame, layer by layer": peak_rss_mb("with torch.no_grad(): m(d, v, s)"),
        "one 640x480 frame, fused": peak_rss_mb("FusedRefiner(m)(d, v, s)"),
        "tiles of 128, layer by layer": peak_rss_mb("refine_tiled(m, d, v, s, 128, fused=False)"),
        "tiles of 128, fused": peak_rss_mb("refine_tiled(m, d, v, s, 128)"),
    }
    return {"ms": rows, "peak_rss_mb": memory}
