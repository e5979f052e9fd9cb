"""Every example runs (at a small size) and draws its figure (the docs' gallery shows them)."""

import importlib.util
import math
import sys
from pathlib import Path

import pytest
import torch

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.fixture(autouse=True)
def _figures():
    """Each test starts with no pyplot figure and leaves none behind; yields the open ones."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.close("all")
    yield plt.get_fignums
    plt.close("all")


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def test_drop_in_layers(_figures):
    loss = load("drop_in_layers").main(["--steps", "3", "--size", "48", "64"])
    assert math.isfinite(loss)
    assert len(_figures()) == 1


@pytest.mark.slow
def test_train_custom_data(tmp_path, _figures):
    assert load("train_custom_data").main(["--root", str(tmp_path / "pairs"), "--scenes", "2"]) == 0
    assert (tmp_path / "pairs" / "run" / "checkpoints" / "last.ckpt").is_file()
    assert (tmp_path / "pairs" / "run" / "refiner.pt").is_file()  # the weights the figure was refined with
    assert len(_figures()) == 1


def test_refine_pair(tmp_path):
    from kstereo.inference.weights import WEIGHTS_DIR

    if not (WEIGHTS_DIR / "refiner.pt").is_file():
        pytest.fail("shipped weights missing: kstereo/weights/refiner.pt")
    out = load("refine_pair").main(["--output", str(tmp_path / "moto"), "--crop", "96"])
    assert (tmp_path / "moto" / "disparity.png").is_file() and 0 <= out["density"] <= 1
    assert (tmp_path / "moto" / "figure.png").is_file()
    titles = [ax.get_title() for ax in out["figure"].axes]
    assert titles[:3] == ["left image", "refined disparity", "p_out"] and titles[3].startswith("semi-dense")


def test_point_cloud(tmp_path):
    out = load("point_cloud").main(["--output", str(tmp_path / "cloud"), "--size", "120", "160"])
    assert (tmp_path / "cloud" / "points.ply").is_file() and out["points"] > 1000
    assert (tmp_path / "cloud" / "figure.png").is_file() and len(out["figure"].axes) == 2
    assert out["median_relative_depth_error"] < 0.02  # measured 0.48% at this size, 0.11% at 640x480


@pytest.mark.slow  # a training loop
def test_stereonet_gwc(_figures):
    example = load("stereonet_gwc")
    net = example.StereoNetGwc(max_disparity=24, channels=16, groups=4)
    left = torch.rand(1, 1, 32, 48)
    assert net.volume(net.tower(left), net.tower(left)).shape == (1, 4, 7, 8, 12)  # group-wise (B, G, D, h, w)
    out = example.main(["--steps", "12", "--size", "48", "64", "--scenes", "1"])
    assert math.isfinite(out["loss"]) and 0 <= out["p_out"] <= 1
    assert out["epe"] < 0.8 * out["first_epe"]  # measured 6.79 -> 4.58 px in 12 steps
    assert len(_figures()) == 1
