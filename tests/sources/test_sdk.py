import sys
from types import SimpleNamespace

import pytest

from kstereo.sources import SourceError, import_realsense, rectified_calibration, select_device

IDENTITY = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]


def intrinsics(**changes):
    values = {"width": 848, "height": 480, "fx": 430.0, "fy": 430.0, "ppx": 423.5, "ppy": 239.5, "coeffs": [0.0] * 5}
    return SimpleNamespace(**{**values, **changes})


def test_rectified_calibration_of_a_d4xx_pair():
    calibration = rectified_calibration("y8", intrinsics(), intrinsics(ppx=425.0), IDENTITY, [-0.0501, 0.0, 0.0])
    assert (calibration.focal, calibration.cx, calibration.cy) == (430.0, 423.5, 239.5)
    assert calibration.baseline == pytest.approx(0.0501)
    assert calibration.doffs == pytest.approx(1.5)  # ppx_right - ppx_left


@pytest.mark.parametrize(
    "fmt, right, rotation, translation, match",
    [
        ("y16", {}, IDENTITY, [-0.05, 0, 0], "Y16 is the unrectified calibration format"),
        ("Y16", {}, IDENTITY, [-0.05, 0, 0], "Y16 is the unrectified"),
        ("rgb8", {}, IDENTITY, [-0.05, 0, 0], "RGB8 is not supported"),
        ("y8", {"width": 640}, IDENTITY, [-0.05, 0, 0], "IR 2 640x480"),
        ("y8", {"coeffs": [0.1, 0, 0, 0, 0]}, IDENTITY, [-0.05, 0, 0], "distortion coefficients are not zero"),
        ("y8", {"fx": 440.0, "fy": 440.0}, IDENTITY, [-0.05, 0, 0], "focal lengths differ"),
        ("y8", {"ppy": 242.0}, IDENTITY, [-0.05, 0, 0], "principal rows differ"),
        ("y8", {}, [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0], [-0.05, 0, 0], "rotation is not the identity"),
        ("y8", {}, IDENTITY, [0.05, 0, 0], r"not \(-baseline, 0, 0\)"),  # IR 2 on the left: swapped
        ("y8", {}, IDENTITY, [-0.05, 0.01, 0], r"not \(-baseline, 0, 0\)"),
    ],
)
def test_rectified_calibration_refuses(fmt, right, rotation, translation, match):
    with pytest.raises(SourceError, match=match):
        rectified_calibration(fmt, intrinsics(), intrinsics(**right), rotation, translation)


def test_rectified_calibration_names_every_problem():
    with pytest.raises(SourceError) as info:
        rectified_calibration("y8", intrinsics(fy=400.0, coeffs=[0.1] * 5), intrinsics(), IDENTITY, [0.05, 0, 0])
    assert str(info.value).count(";") == 2  # distortion; focal lengths; translation


def test_select_device():
    devices = [("111", "Intel RealSense D435"), ("222", "Intel RealSense D415")]
    assert select_device(devices[:1]) == "111"
    assert select_device(devices[:1], "") == "111"
    assert select_device(devices, "222") == "222"
    with pytest.raises(SourceError, match="2 RealSense devices are connected, give one serial: 111"):
        select_device(devices)
    with pytest.raises(SourceError, match=r"no RealSense device with serial 333 \(connected: 111 \(Intel"):
        select_device(devices, "333")
    with pytest.raises(SourceError, match="no RealSense device is connected"):
        select_device([], None)


def test_import_realsense_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # as if it were not installed
    with pytest.raises(ImportError, match=r"pip install 'kstereo\[realsense\]'"):
        import_realsense()


def test_import_realsense_loads_the_sdk(rs):
    assert hasattr(rs, "software_device") and hasattr(rs, "pipeline")
