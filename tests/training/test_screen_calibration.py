import pytest
import torch

from kstereo.data.render import RenderConfig, render_scene
from kstereo.evaluation.runner import evaluable_ground_truth
from kstereo.inference import Selection, StereoPipeline
from kstereo.inference.selection import SCREEN_FEATURES, ScreenCalibration, screen_features
from kstereo.models import BayesianRefiner
from kstereo.training.screen_calibration import ScreenEvidence, fit_screen_calibration, screen_evidence

TINY = RenderConfig(height=40, width=64, min_disparity=2, max_disparity=10, supersample=1)


@pytest.fixture(scope="module")
def scene():
    return {**render_scene(3, TINY), "name": "tiny"}


@pytest.fixture(scope="module")
def pipe():
    torch.manual_seed(0)
    return StereoPipeline(BayesianRefiner(radius=2), 14, Selection(screen_calibration=None), levels=2)


@pytest.mark.parametrize("reach", [0, 3])
def test_screen_evidence_is_the_pipelines_features_and_errors_on_the_evaluable_pixels(scene, pipe, reach):
    pipe = StereoPipeline(pipe.refiner, 14, Selection(screen_calibration=None, full_search_reach=reach), levels=2)
    evidence = screen_evidence(pipe, scene, SCREEN_FEATURES, max_pixels=None)
    gt, known = evaluable_ground_truth(scene, "tiny", 14)
    stage = pipe.match(scene["left"][None], scene["right"][None], all_maps=True)
    disparity, p_out = pipe.predict(stage, everywhere=True)  # the evidence is every pixel's
    selection = pipe.selection  # the default margins: 2 px, 1 on a step's low side
    maps = screen_features(p_out.double(), stage.match.disparity.double(), selection.margin(7), SCREEN_FEATURES,
                           stage.peak_margin, stage.full_search_margin, 0.0, reach,
                           selection.low_side_margin)  # fmt: skip
    assert evidence.features.shape == (int(known.sum()), len(SCREEN_FEATURES)) and evidence.name == "tiny"
    torch.testing.assert_close(evidence.features, maps.permute(0, 2, 3, 1)[known[:, 0]])
    assert torch.equal(evidence.outlier, ((disparity - gt).abs() > 1)[known])
    sample = screen_evidence(pipe, scene, ("logit", "near_edge"), max_pixels=50, seed=1)
    assert sample.features.shape == (50, 2) and sample.outlier.shape == (50,)


def test_screen_evidence_refuses_a_calibrated_pipeline_and_a_pair_without_ground_truth(scene, pipe):
    cal = ScreenCalibration(("logit",), (1.0,), 0.0, 2, 0.0, pipe.selection.reach(pipe.matcher.window), 1)
    calibrated = StereoPipeline(pipe.refiner, 14, Selection(screen_calibration=cal), levels=2)
    with pytest.raises(ValueError, match="hard screens"):
        screen_evidence(calibrated, scene, ("logit",))
    with pytest.raises(ValueError, match="pair 'tiny' lacks disparity"):
        screen_evidence(pipe, {k: v for k, v in scene.items() if k != "disparity"}, ("logit",))


def test_fit_screen_calibration_weighs_groups_and_names_bad_evidence(pipe):
    gen = torch.Generator().manual_seed(0)
    z = torch.randn(4000, 1, generator=gen, dtype=torch.float64)
    always = ScreenEvidence(z, torch.ones(4000, dtype=torch.bool), "a")
    never = ScreenEvidence(z[:100], torch.zeros(100, dtype=torch.bool), "b")
    cal = fit_screen_calibration({"many": [always], "few": [never]}, ("logit",), pipe)
    assert abs(cal.bias) < 0.5  # each group weighs half, whatever its pixel count
    with pytest.raises(ValueError, match="must include 'logit'"):
        fit_screen_calibration({"a": [always]}, ("near_edge",), pipe)
    with pytest.raises(ValueError, match="holds no evaluable pixel"):
        fit_screen_calibration({"a": [ScreenEvidence(z[:0], always.outlier[:0], "e")]}, ("logit",), pipe)
    with pytest.raises(ValueError, match="features for 2 names"):
        fit_screen_calibration({"a": [always]}, ("logit", "near_edge"), pipe)


def test_fit_screen_rates_gives_each_screened_cell_its_weighted_outlier_share(pipe, scene):
    from kstereo.training.screen_calibration import RATE_EVIDENCE, fit_screen_rates

    cells = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=torch.float64)
    # group a: 10 pixels per cell with 1, 2, 5, 8 outliers; group b: near_edge only, never wrong
    z = cells.repeat_interleave(10, 0)
    y = torch.zeros(40, dtype=torch.bool)
    for cell, count in enumerate((1, 2, 5, 8)):
        y[10 * cell : 10 * cell + count] = True
    b = ScreenEvidence(torch.tensor([[1.0, 0, 0]] * 30, dtype=torch.float64), torch.zeros(30, dtype=torch.bool), "b")
    cal, rates = fit_screen_rates({"a": [ScreenEvidence(z, y, "a")], "b": [b]}, pipe)
    # near_edge alone: a's 10 pixels weigh a quarter of a, b's 30 all of b (each group alike): 0.2 * 1/4 / (1/4 + 1)
    assert rates["near_edge"] == pytest.approx(0.05 / 1.25) and rates["beaten"] == pytest.approx(0.5)
    assert rates["near_edge*beaten"] == pytest.approx(0.8) and rates["beaten_reach"] == pytest.approx(0.5)  # empty
    assert rates["share near_edge"] == pytest.approx(1.25 / 2) and cal.screened_independent
    # the calibration gives those rates to those cells, and the network's p_out elsewhere
    w = dict(zip(cal.features, cal.weights, strict=True))
    assert w["logit*unscreened"] == 1.0 and cal.bias == 0.0
    cell = {"near_edge": w["near_edge"], "beaten": w["beaten"],
            "near_edge*beaten": w["near_edge"] + w["beaten"] + w["near_edge*beaten"]}  # fmt: skip
    for name, logit in cell.items():
        assert torch.sigmoid(torch.tensor(logit)).item() == pytest.approx(rates[name])
    assert cal.features == ("logit*unscreened", "near_edge", "beaten", "beaten_reach", "near_edge*beaten",
                            "near_edge*beaten_reach")  # fmt: skip
    with pytest.raises(ValueError, match="features for 3 names"):
        fit_screen_rates({"a": [ScreenEvidence(z[:, :2], y, "a")]}, pipe)
    evidence = screen_evidence(pipe, scene, RATE_EVIDENCE)
    assert evidence.features.shape[1] == 3 and set(evidence.features.unique().tolist()) <= {0.0, 1.0}
