import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from kstereo.data import RenderConfig, render_scene
from kstereo.data.io import DataError, write_image, write_pfm
from kstereo.data.middlebury import MiddleburyDataset, downsample_disparity, motorcycle, read_calib


def make_scene(folder, h=12, w=20):
    folder.mkdir(parents=True)
    write_image(folder / "im0.png", np.random.rand(h, w, 3))
    write_image(folder / "im1.png", np.random.rand(h, w, 3))
    gt = np.random.rand(h, w).astype(np.float32) * 10
    gt[0, 0] = np.inf
    write_pfm(folder / "disp0GT.pfm", gt)
    mask = np.full((h, w), 1.0)
    mask[1, 1] = 128 / 255
    write_image(folder / "mask0nocc.png", mask)
    (folder / "calib.txt").write_text("cam0=[100 0 10; 0 100 6; 0 0 1]\ndoffs=0\nbaseline=193.0\nndisp=64\n")


def test_layout_mask_and_scale(tmp_path):
    make_scene(tmp_path / "trainingH" / "Toy")
    ds = MiddleburyDataset(tmp_path, "H")
    item = ds[0]
    assert item["left"].shape == (1, 12, 20) and item["scale"] == 2.0
    assert np.isinf(item["disparity"][0, 0, 0]) and item["nonoccluded"][0, 0, 0] and not item["nonoccluded"][0, 1, 1]
    assert item["calib"]["focal"] == 100 and item["calib"]["baseline"] == 193.0


def test_errors(tmp_path):
    make_scene(tmp_path / "trainingQ" / "Toy")
    (tmp_path / "trainingQ" / "Toy" / "im1.png").unlink()
    with pytest.raises(DataError, match="im1.png: missing"):
        MiddleburyDataset(tmp_path, "Q")
    with pytest.raises(ValueError, match="resolution"):
        MiddleburyDataset(tmp_path, "X")
    (tmp_path / "bad.txt").write_text("cam0=[1 2]\n")
    with pytest.raises(DataError, match="3x3"):
        read_calib(tmp_path / "bad.txt")


def test_motorcycle_helper():
    item = motorcycle()
    assert item["left"].shape == (1, 500, 741) and item["scale"] == 4.0
    gt = item["disparity"]
    assert np.isinf(gt.numpy()).any() and not np.isnan(gt.numpy()).any()


# --- the two layouts, each scene's ndisp, the CLI ---------------------------------------------

FULL = RenderConfig(height=96, width=128, min_disparity=8, max_disparity=28, supersample=1)


def write_2014_scene(folder, seed, ndisp, width_line=True):
    """A scene folder as the Middlebury 2014 download has it: im0/im1.png, disp0.pfm, calib.txt."""
    folder.mkdir(parents=True)
    views = render_scene(seed, FULL)
    write_image(folder / "im0.png", views["left"][0].numpy())
    write_image(folder / "im1.png", views["right"][0].numpy())
    write_pfm(folder / "disp0.pfm", views["disparity"][0].numpy())
    width = f"width={FULL.width}\nheight={FULL.height}\n" if width_line else ""
    (folder / "calib.txt").write_text(f"cam0=[116 0 64; 0 116 48; 0 0 1]\ndoffs=0\nbaseline=50\n{width}ndisp={ndisp}\n")
    return views


@pytest.fixture(scope="module")
def root_2014(tmp_path_factory):
    root = tmp_path_factory.mktemp("middlebury2014")
    write_2014_scene(root / "Piano-perfect", 1, ndisp=31)
    write_2014_scene(root / "Toy-imperfect", 2, ndisp=40, width_line=False)
    return root


def test_2014_layout_at_every_resolution(root_2014):
    full = MiddleburyDataset(root_2014, "F")
    assert [s.name for s in full.scenes] == ["Piano-perfect", "Toy-imperfect"]
    item = full[0]
    assert item["left"].shape == (1, 96, 128) and item["scale"] == 1.0 and item["max_disparity"] == 31
    assert "nonoccluded" not in item
    half, quarter = MiddleburyDataset(root_2014, "H")[0], MiddleburyDataset(root_2014, "Q")[1]
    assert half["left"].shape == (1, 48, 64) and half["scale"] == 2.0 and half["max_disparity"] == 16  # ceil(31 / 2)
    assert quarter["left"].shape == (1, 24, 32) and quarter["max_disparity"] == 10  # no width line: the images'
    expected = downsample_disparity(item["disparity"][0].numpy(), 2)
    assert np.array_equal(half["disparity"][0].numpy(), expected)
    known = np.isfinite(expected)
    assert known.mean() > 0.8 and np.allclose(
        expected[known] * 2, item["disparity"][0].numpy()[::2, ::2][known], atol=2
    )
    assert torch.allclose(half["left"][0, 0, 0], item["left"][0, :2, :2].mean(), atol=1e-6)


def test_downsampled_plane_is_the_plane_at_block_centres():
    y, x = np.mgrid[0:16, 0:24].astype(np.float64)
    plane = 20 + 0.3 * x - 0.1 * y
    down = downsample_disparity(plane.astype(np.float32), 4)
    yc, xc = np.mgrid[0:4, 0:6] * 4 + 1.5  # block centres in full-size pixels
    assert np.allclose(down, (20 + 0.3 * xc - 0.1 * yc) / 4, atol=1e-5)


def test_middeval3_ndisp_is_already_at_its_resolution(tmp_path):
    make_scene(tmp_path / "trainingQ" / "Toy")  # calib.txt: ndisp=64 and no width line
    item = MiddleburyDataset(tmp_path, "Q")[0]
    assert item["max_disparity"] == 64 and item["left"].shape == (1, 12, 20)  # files at Q, not resampled
    (tmp_path / "trainingQ" / "Toy" / "calib.txt").write_text("cam0=[100 0 10; 0 100 6; 0 0 1]\nwidth=80\nndisp=64\n")
    assert MiddleburyDataset(tmp_path, "Q")[0]["max_disparity"] == 16  # a full-size calib.txt: scaled to 20 px


def test_pairs_take_each_scene_ndisp_unless_overridden(root_2014, tmp_path):
    from kstereo.evaluation import middlebury_pairs

    assert [p["max_disparity"] for p in middlebury_pairs(root_2014, "H")] == [16, 20]
    assert [p["max_disparity"] for p in middlebury_pairs(root_2014, "H", max_disparity=12)] == [12, 12]
    make_scene(tmp_path / "NoRange")
    (tmp_path / "NoRange" / "calib.txt").write_text("cam0=[100 0 10; 0 100 6; 0 0 1]\n")
    with pytest.raises(DataError, match="calib.txt: no ndisp"):
        list(middlebury_pairs(tmp_path, "Q"))
    (tmp_path / "NoRange" / "disp0GT.pfm").unlink()
    with pytest.raises(DataError, match="no ground truth"):
        MiddleburyDataset(tmp_path, "Q")


@pytest.mark.slow  # an evaluation run in a subprocess
def test_evaluate_cli_per_scene_ndisp_and_table5(root_2014, tmp_path):
    from kstereo.models import BayesianRefiner

    weights = tmp_path / "w.pt"
    torch.save({"model": {"radius": 3}, "state_dict": BayesianRefiner().state_dict()}, weights)
    out = subprocess.run(
        [sys.executable, "-m", "kstereo.evaluate", "--dataset", "middlebury", "--root", str(root_2014),
         "--resolution", "H", "--checkpoint", f"refiner={weights}", "--output", str(tmp_path / "e")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    results = json.loads((tmp_path / "e" / "results.json").read_text())
    rows = results["per_image"]["refiner"]
    assert [(r["name"], r["max_disparity"]) for r in rows] == [("Piano-perfect", 16), ("Toy-imperfect", 20)]
    assert (
        results["table5"]["Piano-perfect"]["paper (ours)"] == 0.46
        and results["table5"]["Piano-perfect"]["DCNN"] == 0.40
    )
    assert results["table5"]["Toy-imperfect"]["DCNN"] is None
    report = (tmp_path / "e" / "results.md").read_text()
    mae = rows[0]["mae_validated"]
    assert f"| Piano-perfect | {mae:.2f} ({rows[0]['density']:.0%}) | 0.46 | 0.40 |" in report
    assert "each scene's ndisp" in report
    for figure in ("per_image_refiner.png", "inlier_proportion_refiner.png"):
        assert (tmp_path / "e" / figure).is_file()
