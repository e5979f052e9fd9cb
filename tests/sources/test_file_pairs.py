import numpy as np
import pytest
import torch

from kstereo.data.io import write_image
from kstereo.inference.geometry import StereoCalibration
from kstereo.sources import FilePairs, FramePair, PairSource


def test_file_pairs_from_folders_and_list(tmp_path):
    calibration = StereoCalibration(100.0, 0.1, 2.5, 1.5)
    for side, value in (("left", 0.2), ("right", 0.8)):
        (tmp_path / side).mkdir()
        for name in ("b", "a"):
            write_image(tmp_path / side / f"{name}.png", np.full((4, 6), value, np.float32))
    source = FilePairs.from_folders(tmp_path / "left", tmp_path / "right", calibration)
    assert len(source) == 2
    named = list(source.named())
    assert [name for name, _ in named] == ["a", "b"]
    left, right, got = named[0][1]
    assert got is calibration and left.shape == (1, 1, 4, 6)
    torch.testing.assert_close(right, torch.full((1, 1, 4, 6), 0.8), atol=1 / 255, rtol=0)
    (tmp_path / "pairs.txt").write_text("left/a.png right/b.png first\n")
    listed = FilePairs.from_list(tmp_path / "pairs.txt")
    assert [(name, pair.calibration) for name, pair in listed.named()] == [("first", None)]


def test_file_pairs_errors(tmp_path):
    (tmp_path / "left").mkdir()
    with pytest.raises(ValueError, match="no images"):
        FilePairs.from_folders(tmp_path / "left", tmp_path / "right")
    with pytest.raises(FileNotFoundError, match="pair list not found"):
        FilePairs.from_list(tmp_path / "none.txt")
    missing = FilePairs([(tmp_path / "l.png", tmp_path / "r.png", "x")])
    with pytest.raises(ValueError):
        list(missing)


def test_pair_source_needs_named():
    with pytest.raises(NotImplementedError):
        list(PairSource())
    assert FramePair._fields == ("left", "right", "calibration")
