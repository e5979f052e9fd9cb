import math

import pytest
import torch

from kstereo.metrics import ause, disparity_metrics, sparsification


def test_metrics_values_and_scale():
    gt = torch.tensor([1.0, 2.0, 3.0, float("inf")])
    pred = gt + torch.tensor([0.25, 0.75, 3.0, 0.0])
    p = torch.tensor([0.0, 0.05, 0.5, 0.0])
    m = disparity_metrics(pred, gt, p, 0.05)
    assert (
        m["mae_validated"] == 0.5
        and math.isclose(m["density"], 2 / 3)
        and math.isclose(m["mae_all"], 4 / 3, rel_tol=1e-6)
    )
    assert math.isclose(m["bad0.5_validated"], 0.5) and math.isclose(m["bad2_all"], 1 / 3, rel_tol=1e-6)
    scaled = disparity_metrics(pred, gt, p, 0.05, scale=4.0)
    assert scaled["mae_validated"] == 2.0
    with pytest.raises(ValueError, match="threshold"):
        disparity_metrics(pred, gt, p, 1.5)


def test_sparsification_oracle_is_best():
    err = torch.rand(1000)
    assert ause(err, err) == 0.0
    assert ause(err, torch.rand(1000)) > 0.05
    curve = sparsification(err, err)
    assert (curve[1:] <= curve[:-1] + 1e-6).all()
