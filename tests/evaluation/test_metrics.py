import math

import pytest
import torch

from kstereo.evaluation.metrics import ause, disparity_metrics, error_budget, sparsification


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


def test_error_budget_parts_add_up_to_the_validated_mae():
    gen = torch.Generator().manual_seed(0)
    err = torch.rand(2000, generator=gen).pow(4) * 20  # mostly sub-pixel, a tail of gross errors
    err[::97] = math.inf  # not finite: left out, as the MAE leaves it out
    validated = torch.rand(2000, generator=gen) < 0.6
    kept = validated & torch.isfinite(err)
    budget = error_budget(err, validated, scale=4.0)
    assert sum(part for *_, part in budget["bins"]) == pytest.approx(budget["mae"], rel=1e-9)
    assert budget["mae"] == pytest.approx(float(4 * err[kept].mean()), rel=1e-6)
    assert sum(share for *_, share, _ in budget["bins"]) == pytest.approx(1.0)
    # the bins are on the unscaled error: the gross shares' scale
    gross = [share for low, _, share, _ in budget["bins"] if low >= 1.0]
    assert sum(gross) == pytest.approx(float((err[kept] >= 1).float().mean()))
    assert budget["mae_within_1px"] == pytest.approx(float(4 * err[kept & (err <= 1)].mean()), rel=1e-6)
    # a per-pixel scale (pooled datasets at several resolutions) gives the same as a number
    per_pixel = error_budget(err, validated, torch.full_like(err, 4.0))
    flat = [v for row in per_pixel["bins"] for v in row]
    assert flat == pytest.approx([v for row in budget["bins"] for v in row])
    assert per_pixel["mae"] == pytest.approx(budget["mae"])


def test_error_budget_edges_and_empty_selection():
    err = torch.tensor([0.2, 1.5, 30.0])
    budget = error_budget(err, torch.ones(3, dtype=torch.bool), edges=(1.0, 10.0))
    assert [(lo, hi) for lo, hi, *_ in budget["bins"]] == [(0.0, 1.0), (1.0, 10.0), (10.0, math.inf)]
    none = error_budget(err, torch.zeros(3, dtype=torch.bool))
    assert math.isnan(none["mae"]) and math.isnan(none["mae_within_1px"])
    assert all(math.isnan(share) and math.isnan(part) for *_, share, part in none["bins"])
    with pytest.raises(ValueError, match="same shape"):
        error_budget(err, torch.ones(4, dtype=torch.bool))
    for edges in ((), (1.0, 1.0), (-1.0, 2.0)):
        with pytest.raises(ValueError, match="positive and increasing"):
            error_budget(err, torch.ones(3, dtype=torch.bool), edges=edges)
