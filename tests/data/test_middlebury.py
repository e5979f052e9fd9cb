import numpy as np
import pytest

from kstereo.data.io import DataError, write_image, write_pfm
from kstereo.data.middlebury import MiddleburyDataset, motorcycle, read_calib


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
