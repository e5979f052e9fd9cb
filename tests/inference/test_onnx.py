import numpy as np
import pytest
import torch

from kstereo.models import BayesianRefiner


def test_onnx_export_matches_pytorch(tmp_path):
    ort = pytest.importorskip("onnxruntime")
    from kstereo.inference.onnx import export_onnx

    model = BayesianRefiner(radius=3).eval()
    with torch.no_grad():  # a non-trivial delta
        model.regression[-1].weight_mu.mul_(100)
    path = export_onnx(model, tmp_path / "r.onnx")
    assert not model.training
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    for h, w in ((48, 80), (37, 53)):  # dynamic H, W
        d = (torch.rand(2, 1, h, w) * 40).round()
        v, s = torch.rand(2, 7, h, w) * 2 - 1, (torch.rand(2, 7, h, w) > 0.1).float()
        ref = model(d, v, s)
        disp, p_out = session.run(None, {"d_raw": d.numpy(), "cost_volume": v.numpy(), "support": s.numpy()})
        np.testing.assert_allclose(disp, ref.disparity.detach().numpy(), atol=1e-4)
        np.testing.assert_allclose(p_out, ref.p_out.detach().numpy(), atol=1e-4)


def test_onnx_export_with_cues(tmp_path):
    ort = pytest.importorskip("onnxruntime")
    from kstereo.inference.onnx import export_onnx

    model = BayesianRefiner(radius=3, cue_channels=4).eval()
    session = ort.InferenceSession(str(export_onnx(model, tmp_path / "c.onnx")), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["d_raw", "cost_volume", "support", "cues"]
    d, v, s, c = (
        (torch.rand(1, 1, 40, 56) * 30).round(),
        torch.rand(1, 7, 40, 56),
        torch.ones(1, 7, 40, 56),
        torch.rand(1, 4, 40, 56),
    )
    ref = model(d, v, s, c)
    feed = {"d_raw": d.numpy(), "cost_volume": v.numpy(), "support": s.numpy(), "cues": c.numpy()}
    np.testing.assert_allclose(session.run(None, feed)[1], ref.p_out.detach().numpy(), atol=1e-4)
