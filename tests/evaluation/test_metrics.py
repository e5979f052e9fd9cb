import math

import pytest
import torch

from kstereo.evaluation.metrics import ause, disparity_metrics, sparsification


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


def test_calibration_of_a_perfectly_calibrated_p_out():
    from kstereo.evaluation.metrics import calibration

    gen = torch.Generator().manual_seed(0)
    p = torch.rand(200_000, generator=gen)
    outlier = torch.rand(200_000, generator=gen) < p  # outliers at exactly the predicted rate
    cal = calibration(p, outlier)
    assert cal["ece"] < 0.01 and len(cal["bins"]) == 10
    overconfident = calibration(p * 0.1, outlier)  # says 10x fewer outliers than there are
    assert overconfident["ece"] > 0.4


def test_calibration_counts_every_pixel_once():
    from kstereo.evaluation.metrics import calibration

    p = torch.tensor([0.0, 0.05, 0.1, 0.55, 1.0])
    bins = calibration(p, torch.tensor([0, 0, 1, 1, 1]).bool())["bins"]
    assert [int(b[2]) for b in bins] == [2, 1, 0, 0, 0, 1, 0, 0, 0, 1]


def test_subpixel_gain_only_counts_right_integers():
    from kstereo.evaluation.metrics import subpixel_gain

    err = torch.tensor([0.1, 0.2, 5.0])
    parabola = torch.tensor([0.3, 0.2, 0.0])
    raw = torch.tensor([0.5, 0.9, 4.0])  # the last raw integer is wrong: excluded
    assert subpixel_gain(err, parabola, raw, torch.ones(3, dtype=torch.bool)) == pytest.approx(0.5 / 0.3)
    assert math.isnan(subpixel_gain(err, parabola, raw, torch.zeros(3, dtype=torch.bool)))
