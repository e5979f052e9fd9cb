import numpy as np
import pytest
import torch

from kstereo.data.io import write_ply
from kstereo.inference.geometry import StereoCalibration, disparity_to_points


def read_ply(path):
    """Minimal reader for the files write_ply makes (the test's own parser, not the writer's)."""
    data = path.read_bytes()
    header, body = data.split(b"end_header\n", 1)
    lines = header.decode().splitlines()
    assert lines[:2] == ["ply", "format binary_little_endian 1.0"]
    count = int(lines[2].split()[-1])
    props = [line.split() for line in lines[3:]]
    dtype = [(name, "<f4" if kind == "float" else "u1") for _, kind, name in props]
    return np.frombuffer(body, dtype=dtype, count=count)


def test_points_follow_the_stereo_formula():
    calib = StereoCalibration(focal=200.0, baseline=0.5, cx=3.0, cy=2.0, doffs=4.0)
    disparity = torch.tensor([[16.0, 6.0, -10.0], [float("inf"), 36.0, 1.0]])
    points, index = disparity_to_points(disparity, calib)
    assert index.tolist() == [0, 1, 4, 5]  # d + doffs <= 0 and inf are dropped
    ys, xs = index // 3, index % 3
    z = 200 * 0.5 / (disparity.flatten()[index] + 4.0)
    torch.testing.assert_close(points[:, 2], z)
    torch.testing.assert_close(points[:, 0], (xs - 3.0) * z / 200)
    torch.testing.assert_close(points[:, 1], (ys - 2.0) * z / 200)


def test_mask_selects_pixels_and_shapes_are_checked():
    calib = StereoCalibration(100.0, 1.0, 0.0, 0.0)
    mask = torch.tensor([[True, False], [False, True]])
    _, index = disparity_to_points(torch.full((2, 2), 5.0), calib, mask)
    assert index.tolist() == [0, 3]
    with pytest.raises(ValueError, match="mask"):
        disparity_to_points(torch.full((2, 2), 5.0), calib, torch.ones(3, 2, dtype=torch.bool))
    with pytest.raises(ValueError, match="disparity must have shape"):
        disparity_to_points(torch.ones(1, 2, 2), calib)


def test_calibration_parsing(tmp_path):
    assert StereoCalibration.parse("700,0.12,320,240,2") == StereoCalibration(700, 0.12, 320, 240, 2)
    calib_txt = tmp_path / "calib.txt"
    calib_txt.write_text(
        "cam0=[3997.684 0 1176.728; 0 3997.684 1011.728; 0 0 1]\n"
        "cam1=[3997.684 0 1307.839; 0 3997.684 1011.728; 0 0 1]\n"
        "doffs=131.111\nbaseline=193.001\nwidth=2964\nheight=1988\nndisp=280\n"
    )
    assert StereoCalibration.parse(str(calib_txt)) == StereoCalibration(3997.684, 193.001, 1176.728, 1011.728, 131.111)
    for bad, match in [("1,2,3", "focal,baseline,cx,cy"), ("a,b,c,d", "focal,baseline"), ("0,1,2,3", "> 0")]:
        with pytest.raises(ValueError, match=match):
            StereoCalibration.parse(bad)
    with pytest.raises(ValueError, match="finite"):
        StereoCalibration(float("nan"), 1.0, 0.0, 0.0)
    (tmp_path / "nob.txt").write_text("cam0=[1 0 0; 0 1 0; 0 0 1]\n")
    with pytest.raises(ValueError, match="lacks baseline"):
        StereoCalibration.parse(str(tmp_path / "nob.txt"))


def test_ply_round_trip(tmp_path):
    points = np.array([[0.0, 1.0, 2.0], [-1.5, 0.25, 9.0]])
    write_ply(tmp_path / "a.ply", points, np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.0]]))
    vertices = read_ply(tmp_path / "a.ply")
    np.testing.assert_allclose(np.stack([vertices[a] for a in "xyz"], 1), points)
    assert vertices["red"].tolist() == [255, 0] and vertices["blue"].tolist() == [128, 0]
    write_ply(tmp_path / "b.ply", points)
    assert read_ply(tmp_path / "b.ply").dtype.names == ("x", "y", "z")
    with pytest.raises(ValueError, match=r"points must have shape \(N, 3\)"):
        write_ply(tmp_path / "c.ply", np.zeros((2, 2)))
    with pytest.raises(ValueError, match="colors"):
        write_ply(tmp_path / "c.ply", points, np.zeros((3, 3)))
