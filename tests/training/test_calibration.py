import pytest
import torch

from kstereo.data.cache import match_item
from kstereo.data.render import RenderConfig, render_scene
from kstereo.inference.weights import load_refiner, save_weights
from kstereo.matching import HierarchicalZNCCMatcher
from kstereo.models import BayesianRefiner, FusedRefiner
from kstereo.training.calibration import (
    fit_delta_offset,
    fit_logistic,
    fit_p_out_calibration,
    regression_bias_key,
    shift_delta,
    with_p_out_calibration,
)

TINY = RenderConfig(height=48, width=80, focal=72.5, min_disparity=3, max_disparity=16, supersample=1)


@pytest.fixture(scope="module")
def records():
    matcher = HierarchicalZNCCMatcher(20, levels=2)
    out = []
    for seed in (1, 2):
        scene = render_scene(seed, TINY)
        out.append(match_item({**scene, "name": str(seed)}, matcher, cues=True))
    return out


def test_fit_logistic_recovers_a_known_map():
    gen = torch.Generator().manual_seed(1)
    z = torch.randn(100_000, generator=gen, dtype=torch.float64) * 2
    y = torch.rand(100_000, generator=gen, dtype=torch.float64) < torch.sigmoid(0.5 * z - 1.5)
    scale, shift = fit_logistic(z, y)
    assert scale == pytest.approx(0.5, abs=0.03) and shift == pytest.approx(-1.5, abs=0.05)
    with pytest.raises(ValueError, match="no evaluable pixels"):
        fit_logistic(torch.zeros(0), torch.zeros(0, dtype=torch.bool))


def test_calibrated_refiner_applies_the_map_on_every_path(records):
    torch.manual_seed(0)
    plain = BayesianRefiner(radius=3).eval()
    calibrated = BayesianRefiner(radius=3, p_out_calibration=(1.7, 0.8)).eval()
    calibrated.load_state_dict(plain.state_dict())  # the map is a setting: the state dict is the same
    r = records[0]
    inputs = [r[k][None].float() for k in ("d_raw", "cost_volume", "support")]
    p = plain.predict(*inputs).p_out.double()
    want = torch.sigmoid(1.7 * torch.log(p / (1 - p)) + 0.8)
    torch.testing.assert_close(calibrated.predict(*inputs).p_out.double(), want, atol=1e-5, rtol=0)
    torch.testing.assert_close(FusedRefiner(calibrated)(*inputs).p_out.double(), want, atol=1e-5, rtol=0)


def test_fit_on_records_and_ship_with_the_map(records, tmp_path):
    from kstereo.inference.weights import shipped_weights

    refiner, _ = load_refiner(shipped_weights())  # trained: its p_out ranks outliers
    scale, shift = fit_p_out_calibration(refiner, records, max_disparity=20)
    assert scale > 0
    source = tmp_path / "w.pt"
    save_weights(shipped_weights(), source, model_changes={"p_out_calibration": [1.0, 0.0]})
    path = save_weights(source, tmp_path / "cal.pt", model_changes={"p_out_calibration": [scale, shift]})
    loaded, config = load_refiner(path)
    assert loaded.head.calibration == pytest.approx((scale, shift)) and config["model"]["p_out_calibration"]
    # refitting the calibrated refiner finds the identity: the logit is read before the map
    again = fit_p_out_calibration(loaded, records, max_disparity=20)
    assert again == pytest.approx((scale, shift), abs=1e-4)  # p_out passes through float32


def test_errors(records):
    from kstereo.inference.weights import shipped_weights

    inverted, _ = load_refiner(shipped_weights())
    with torch.no_grad():  # the logit negated: p_out high on inliers, low on outliers
        inverted.head.reduce.weight.neg_()
        inverted.head.reduce.bias.neg_()
    with pytest.raises(ValueError, match="does not rank outliers"):
        fit_p_out_calibration(inverted, records, 20)
    with pytest.raises(ValueError, match="without an outlier branch"):
        fit_p_out_calibration(BayesianRefiner(outlier_branch=False), records, 20)
    with pytest.raises(ValueError, match="calibration scale must be > 0.0"):
        BayesianRefiner(p_out_calibration=(0.0, 1.0))
    with pytest.raises(ValueError, match=r"calibration must be \(scale, shift\)"):
        BayesianRefiner(p_out_calibration=(1.0,))


def test_evidence_calibration_adds_the_weighted_cues_and_delta_on_every_path(records):
    torch.manual_seed(0)
    plain = BayesianRefiner(radius=3, cue_channels=6).eval()
    weights = (1.7, 0.8, 0.3, -0.2, 0.5, 0.1, 0.9, -0.4, 0.25)  # scale, shift, 6 cues, |delta|
    calibrated = BayesianRefiner(radius=3, cue_channels=6, p_out_calibration=weights).eval()
    calibrated.load_state_dict(plain.state_dict())  # a setting: the state dict is the same
    r = records[0]
    inputs = [r[k][None].float() for k in ("d_raw", "cost_volume", "support")]
    cues = r["cues"][None].float()
    out = plain.predict(*inputs, cues)
    p = out.p_out.double()
    evidence = torch.cat([cues.double(), out.delta.abs().double()], 1)
    term = (evidence * torch.tensor(weights[2:], dtype=torch.float64).view(1, -1, 1, 1)).sum(1, keepdim=True)
    want = torch.sigmoid(1.7 * torch.log(p / (1 - p)) + 0.8 + term)
    torch.testing.assert_close(calibrated.predict(*inputs, cues).p_out.double(), want, atol=1e-5, rtol=0)
    torch.testing.assert_close(FusedRefiner(calibrated)(*inputs, cues).p_out.double(), want, atol=1e-5, rtol=0)
    assert calibrated.double().evidence_weights.dtype == torch.float64  # follows .to()


def test_fit_with_evidence_recovers_the_platt_map_and_the_evidence_weights(records):
    from kstereo.inference.weights import shipped_weights

    refiner, _ = load_refiner(shipped_weights())
    weights = fit_p_out_calibration(refiner, records, max_disparity=20, evidence=True)
    assert len(weights) == 2 + refiner.cue_channels + 1 and weights[0] > 0
    refiner_again = BayesianRefiner(**{**_config(), "p_out_calibration": weights}).eval()
    refiner_again.load_state_dict(refiner.state_dict())
    # refitting the calibrated refiner finds the same map: features are read before any map
    again = fit_p_out_calibration(refiner_again, records, max_disparity=20, evidence=True)
    assert again == pytest.approx(weights, abs=1e-3)


def _config() -> dict:
    from kstereo.inference.weights import shipped_weights

    return dict(load_refiner(shipped_weights())[1]["model"])


def test_fit_logistic_on_several_features():
    gen = torch.Generator().manual_seed(2)
    x = torch.randn(200_000, 3, generator=gen, dtype=torch.float64)
    w = torch.tensor([1.5, -0.5, 0.8], dtype=torch.float64)
    y = torch.rand(200_000, generator=gen, dtype=torch.float64) < torch.sigmoid(x @ w - 1)
    assert fit_logistic(x, y) == pytest.approx((1.5, -1.0, -0.5, 0.8), abs=0.05)


def test_evidence_weights_must_match_the_cues():
    with pytest.raises(ValueError, match="4 evidence weights"):
        BayesianRefiner(cue_channels=3, p_out_calibration=(1.0, 0.0, 0.5))
    with pytest.raises(ValueError, match="evidence weight"):
        BayesianRefiner(cue_channels=0, p_out_calibration=(1.0, 0.0, float("nan")))


def test_shift_delta_moves_every_path_by_the_offset(records):
    torch.manual_seed(0)
    refiner = BayesianRefiner(radius=3, cue_channels=6).eval()
    r = records[0]
    inputs = [r[k][None].float() for k in ("d_raw", "cost_volume", "support")]
    cues = r["cues"][None].float()
    shifted = shift_delta(refiner, 0.125)
    for model in (lambda m: m.predict, lambda m: FusedRefiner(m)):
        before, after = model(refiner)(*inputs, cues), model(shifted)(*inputs, cues)
        torch.testing.assert_close(after.delta, before.delta - 0.125, atol=1e-5, rtol=0)
    key = regression_bias_key(refiner)
    changed = [k for k, v in shifted.state_dict().items() if not torch.equal(v, refiner.state_dict()[k])]
    assert changed == [key]  # one weight: the last regression layer's bias mean


def test_fit_delta_offset_finds_a_known_bias(records):
    from kstereo.inference.weights import shipped_weights

    refiner, _ = load_refiner(shipped_weights())
    base = fit_delta_offset(refiner, records, max_disparity=20)
    assert abs(base) < 0.3
    biased = fit_delta_offset(shift_delta(refiner, -0.2), records, max_disparity=20)  # delta 0.2 px higher
    assert biased == pytest.approx(base + 0.2, abs=0.02)
    unbiased = fit_delta_offset(shift_delta(refiner, base), records, max_disparity=20)
    assert abs(unbiased) < abs(base) + 1e-6 and abs(unbiased) < 0.02
    with pytest.raises(ValueError, match="outlier branch"):
        fit_delta_offset(BayesianRefiner(outlier_branch=False), records, 20)
    with pytest.raises(ValueError, match="no validated pixel"):
        fit_delta_offset(refiner, records, 20, threshold=0.0)
    with pytest.raises(ValueError, match="threshold must be in"):
        fit_delta_offset(refiner, records, 20, threshold=1.5)
    with pytest.raises(ValueError, match="offset must be a finite number"):
        shift_delta(refiner, float("nan"))


def test_with_p_out_calibration_equals_a_refiner_built_with_it(records):
    torch.manual_seed(0)
    plain = BayesianRefiner(radius=3, cue_channels=6).eval()
    weights = (1.5, -0.5, *([0.1] * 7))
    built = BayesianRefiner(radius=3, cue_channels=6, p_out_calibration=weights).eval()
    built.load_state_dict(plain.state_dict())
    r = records[0]
    inputs = [r[k][None].float() for k in ("d_raw", "cost_volume", "support")] + [r["cues"][None].float()]
    torch.testing.assert_close(
        with_p_out_calibration(plain, weights).predict(*inputs).p_out, built.predict(*inputs).p_out
    )
    with pytest.raises(ValueError, match="p_out_calibration must be"):
        with_p_out_calibration(plain, (1.0, 0.0, 0.5))
    with pytest.raises(ValueError, match="no p_out calibration"):
        with_p_out_calibration(BayesianRefiner(outlier_branch=False), (1.0, 0.0))


def test_save_weights_replaces_state_entries_and_refuses_bad_ones(tmp_path):
    from kstereo.inference.weights import shipped_weights

    refiner, _ = load_refiner(shipped_weights())
    key = regression_bias_key(refiner)
    value = shift_delta(refiner, 0.05).state_dict()[key]
    loaded, _ = load_refiner(save_weights(shipped_weights(), tmp_path / "s.pt", state_changes={key: value}))
    assert torch.equal(loaded.state_dict()[key], value)
    with pytest.raises(ValueError, match="does not fit the checkpoint"):
        save_weights(shipped_weights(), tmp_path / "b.pt", state_changes={"nope": value})
    with pytest.raises(ValueError, match="does not fit the checkpoint"):
        save_weights(shipped_weights(), tmp_path / "b.pt", state_changes={key: torch.zeros(3)})
    assert not (tmp_path / "b.pt").exists()
