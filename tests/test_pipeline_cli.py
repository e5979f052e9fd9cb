import subprocess
import sys

import numpy as np
import pytest
import torch

from kstereo.data.io import read_pfm, write_image
from kstereo.data.render import RenderConfig, render_scene
from kstereo.models import BayesianRefiner
from kstereo.pipeline import StereoPipeline
from kstereo.training.checkpoint import CheckpointError

CFG = RenderConfig(height=60, width=96, focal=87.0, min_disparity=4, max_disparity=20, supersample=1)


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    path = tmp_path_factory.mktemp("w") / "refiner.pt"
    model = BayesianRefiner(radius=3)
    torch.save({"model": {"radius": 3}, "state_dict": model.state_dict(), "meta": {"levels": 2}}, path)
    return path


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pair")
    scene = render_scene(11, CFG)
    write_image(folder / "left.png", scene["left"][0].numpy(), 16)
    write_image(folder / "right.png", scene["right"][0].numpy(), 16)
    return folder, scene


def test_pipeline_from_checkpoint(weights, pair):
    _, scene = pair
    pipe = StereoPipeline.from_checkpoint(weights, max_disparity=24)
    out = pipe(scene["left"][None], scene["right"][None])
    assert out.disparity.shape == out.p_out.shape == out.raw_disparity.shape == out.validated.shape == (1, 1, 60, 96)
    assert out.validated.dtype == torch.bool
    rgb = pipe(scene["left_rgb"][None], scene["right_rgb"][None])  # colour works too
    assert rgb.disparity.shape == (1, 1, 60, 96)


def test_pipeline_rejects_bad_input(weights):
    pipe = StereoPipeline.from_checkpoint(weights, max_disparity=24)
    with pytest.raises(ValueError, match="same shape"):
        pipe(torch.rand(1, 1, 30, 40), torch.rand(1, 3, 30, 40))
    with pytest.raises(ValueError, match="smaller than the image width"):
        pipe(torch.rand(1, 1, 30, 20), torch.rand(1, 1, 30, 20))
    with pytest.raises(ValueError, match="threshold"):
        StereoPipeline(BayesianRefiner(), threshold=2.0)


def test_other_architecture_names_tensors(tmp_path):
    path = tmp_path / "w.pt"
    state = BayesianRefiner(radius=2).state_dict()
    torch.save({"model": {"radius": 3}, "state_dict": state}, path)
    with pytest.raises(CheckpointError, match="another architecture.*stem.0.weight"):
        StereoPipeline.from_checkpoint(path)


def test_pickled_objects_are_refused(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"model": {"radius": 3}, "state_dict": {}, "meta": {"x": np.dtype("float32").type}}, path)
    with pytest.raises(CheckpointError, match="refused"):
        StereoPipeline.from_checkpoint(path)


def refine(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "kstereo.refine", *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=300
    )


def test_refine_cli_writes_outputs(weights, pair, tmp_path):
    folder, scene = pair
    out = refine(
        folder / "left.png",
        folder / "right.png",
        "--max-disparity",
        24,
        "--output",
        tmp_path / "res",
        "--checkpoint",
        weights,
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    for name in (
        "disparity.pfm",
        "p_out.pfm",
        "disparity_semidense.pfm",
        "raw_disparity.pfm",
        "disparity.png",
        "p_out.png",
    ):
        assert (tmp_path / "res" / name).is_file(), name
    disp = read_pfm(tmp_path / "res" / "disparity.pfm")
    semi = read_pfm(tmp_path / "res" / "disparity_semidense.pfm")
    p_out = read_pfm(tmp_path / "res" / "p_out.pfm")
    assert disp.shape == (60, 96) and np.isfinite(disp).all()
    np.testing.assert_array_equal(np.isinf(semi), p_out > 0.05)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda f, t: (f / "left.png", f / "missing.png", 24, t / "o"), "missing.png: image file not found"),
        (lambda f, t: (f / "left.png", f / "right.png", 500, t / "o"), "smaller than the image width"),
    ],
)
def test_refine_cli_errors(weights, pair, tmp_path, make, match):
    folder, _ = pair
    left, right, dmax, output = make(folder, tmp_path)
    out = refine(left, right, "--max-disparity", dmax, "--output", output, "--checkpoint", weights, cwd=tmp_path)
    assert out.returncode != 0 and match in out.stderr and "Traceback" not in out.stderr
    assert not output.exists()  # nothing half-written


def test_refine_cli_size_mismatch(weights, pair, tmp_path):
    folder, scene = pair
    write_image(tmp_path / "small.png", scene["right"][0, :, :50].numpy())
    out = refine(
        folder / "left.png",
        tmp_path / "small.png",
        "--max-disparity",
        24,
        "--output",
        tmp_path / "o",
        "--checkpoint",
        weights,
        cwd=tmp_path,
    )
    assert out.returncode == 2 and "differ" in out.stderr and not (tmp_path / "o").exists()


@pytest.mark.parametrize("tile", [16, 48])
def test_tiled_equals_full_frame(tile):
    from kstereo.pipeline import refine_tiled

    model = BayesianRefiner(radius=3).eval()
    d = (torch.rand(1, 1, 70, 101) * 40).round()
    v, s = torch.rand(1, 7, 70, 101), torch.ones(1, 7, 70, 101)
    full = model(d, v, s)
    disp, p_out = refine_tiled(model, d, v, s, tile)
    torch.testing.assert_close(disp, full.disparity, atol=1e-5, rtol=0)
    torch.testing.assert_close(p_out, full.p_out, atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="multiple of 16"):
        refine_tiled(model, d, v, s, 20)


def test_onnx_export_matches_pytorch(tmp_path):
    ort = pytest.importorskip("onnxruntime")
    from kstereo.export import export_onnx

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
