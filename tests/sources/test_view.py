import sys

import numpy as np
import pytest
import torch

from kstereo.inference import PipelineResult
from kstereo.inference.geometry import StereoCalibration
from kstereo.sources.view import ENTITIES, RerunView, import_rerun, view_images


def result_of(height=6, width=8):
    disparity = torch.full((1, 1, height, width), 4.0)
    validated = torch.ones_like(disparity, dtype=torch.bool)
    validated[..., 0, :] = False  # the first row is not validated
    return PipelineResult(disparity, torch.rand_like(disparity), disparity, validated)


def test_view_images():
    left = torch.linspace(0, 1, 48).view(1, 1, 6, 8)
    pictures = view_images(left, result_of(), max_disparity=8)
    assert pictures["left"].dtype == np.uint8 and pictures["left"][-1, -1] == 255
    assert pictures["disparity"].shape == (6, 8, 3)
    assert (pictures["disparity"][0] == 0).all() and (pictures["disparity"][1:].sum(-1) > 0).all()


def test_import_rerun_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)
    with pytest.raises(ImportError, match=r"pip install 'kstereo\[view\]'"):
        import_rerun()


def entity_rows(path):
    from rerun.chunk import RrdReader

    rows = {}
    for chunk in RrdReader(path).store().stream():
        name = str(chunk.entity_path).lstrip("/")
        rows[name] = rows.get(name, 0) + chunk.num_rows
    return rows


def test_rerun_file(tmp_path):
    pytest.importorskip("rerun", reason="rerun-sdk (kstereo[view]) is not installed")
    calibration = StereoCalibration(10.0, 0.05, 3.5, 2.5)
    with pytest.raises(ValueError, match="spawn=True or a save path"):
        RerunView(calibration, (6, 8), 8)
    view = RerunView(calibration, (6, 8), 8, save=tmp_path / "run.rrd")
    counts = [view.log(index, torch.rand(1, 1, 6, 8), result_of()) for index in range(3)]
    view.close()
    assert counts == [40] * 3  # 5 validated rows of 8
    rows = entity_rows(tmp_path / "run.rrd")
    assert all(rows[name] == 3 for name in ENTITIES), rows
    assert rows["world/camera"] == 1  # the pinhole, static


@pytest.mark.slow
def test_cli_rerun_file(rendered_run):
    output, rrd = rendered_run
    if rrd is None:
        pytest.skip("rerun-sdk (kstereo[view]) is not installed")
    rows = entity_rows(rrd)
    assert all(rows[name] == 2 for name in ENTITIES), rows  # --frames 2
