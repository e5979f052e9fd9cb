import pytest
import torch
import torch.nn.functional as F

from kstereo.models import BayesianRefiner
from kstereo.training.outlier_tuning import (
    OutlierFeatures,
    branch_p_out,
    branch_parameters,
    branch_state,
    outlier_features,
    pair_features,
    tune_outlier_branch,
)


def _inputs(seed: int = 0, height: int = 12, width: int = 16):
    gen = torch.Generator().manual_seed(seed)
    d = torch.randint(3, 9, (1, 1, height, width), generator=gen).float()
    volume = torch.rand(1, 5, height, width, generator=gen) * 2 - 1
    support = torch.ones(1, 5, height, width)
    return d, volume, support


def _scene(refiner, seed: int = 0, counted=None) -> OutlierFeatures:
    d, v, s = _inputs(seed)
    gen = torch.Generator().manual_seed(seed + 100)
    gt = d + torch.where(torch.rand(d.shape, generator=gen) < 0.3, 3.0, 0.2)  # 30% outliers
    counted = torch.ones_like(d, dtype=torch.bool) if counted is None else counted
    return outlier_features(refiner, d, v, s, None, gt, counted)


@pytest.fixture
def refiner():
    torch.manual_seed(0)
    return BayesianRefiner(radius=2).eval()


def test_features_shapes_and_labels(refiner):
    counted = torch.zeros(1, 1, 12, 16, dtype=torch.bool)
    counted[..., :6, :] = True
    scene = _scene(refiner, counted=counted)
    assert scene.features.shape == (1, refiner.context.out_channels + 40, 12, 16)
    assert scene.delta.shape == scene.outlier.shape == scene.counted.shape == (1, 1, 12, 16)
    assert scene.cues is None
    assert not scene.outlier[~counted].any()  # labels only where the loss counts
    assert scene.outlier[counted].any()


def test_branch_p_out_equals_the_single_pass(refiner):
    d, v, s = _inputs()
    scene = outlier_features(refiner, d, v, s, None, d, torch.ones_like(d, dtype=torch.bool))
    with torch.no_grad():
        p = branch_p_out(refiner, scene)
    torch.testing.assert_close(p, refiner.predict(d, v, s).p_out, rtol=1e-5, atol=1e-6)


def test_with_cues_and_calibration_evidence():
    torch.manual_seed(0)
    refiner = BayesianRefiner(radius=2, cue_channels=2, p_out_calibration=(1.2, -0.3, 0.5, -0.4, 0.7)).eval()
    d, v, s = _inputs()
    cues = torch.rand(1, 3, 12, 16)
    scene = outlier_features(refiner, d, v, s, cues, d, torch.ones_like(d, dtype=torch.bool))
    assert scene.cues.shape == (1, 2, 12, 16)
    with torch.no_grad():
        expected = refiner.predict(d, v, s, cues).p_out
        torch.testing.assert_close(branch_p_out(refiner, scene), expected, rtol=1e-5, atol=1e-6)


def test_tuning_moves_the_branch_alone_and_fits(refiner):
    scenes = [_scene(refiner, seed) for seed in range(2)]

    def loss(model):
        with torch.no_grad():
            bce = [
                F.binary_cross_entropy(branch_p_out(model, sc).clamp(1e-7, 1 - 1e-7), sc.outlier.float())
                for sc in scenes
            ]
        return float(sum(bce))

    tuned = tune_outlier_branch(refiner, scenes, epochs=30, lr=1e-2, pull=0.0)
    assert loss(tuned) < 0.9 * loss(refiner)
    d, v, s = _inputs()
    before, after = refiner.predict(d, v, s), tuned.predict(d, v, s)
    assert torch.equal(before.disparity, after.disparity)  # the trunk and regression are untouched
    assert not torch.equal(before.p_out, after.p_out)
    moved = {n for n, p in tuned.named_parameters() if not torch.equal(p, dict(refiner.named_parameters())[n])}
    assert moved and moved <= set(branch_parameters(tuned))
    assert not any(n.endswith("_rho") for n in moved)
    assert tuned is not refiner and all(p.requires_grad for p in refiner.parameters())


def test_pull_holds_the_weights(refiner):
    scenes = [_scene(refiner)]
    free = tune_outlier_branch(refiner, scenes, epochs=10, lr=1e-2, pull=0.0)
    held = tune_outlier_branch(refiner, scenes, epochs=10, lr=1e-2, pull=1e4)

    def distance(model):
        start = branch_parameters(refiner)
        return sum(float((p - start[n]).detach().abs().sum()) for n, p in branch_parameters(model).items())

    assert distance(held) < 0.5 * distance(free)


def test_deterministic(refiner):
    scenes = [_scene(refiner, seed) for seed in range(3)]
    a = tune_outlier_branch(refiner, scenes, epochs=3, seed=1)
    b = tune_outlier_branch(refiner, scenes, epochs=3, seed=1)
    for (n, p), q in zip(a.named_parameters(), b.parameters(), strict=True):
        assert torch.equal(p, q), n


def test_errors(refiner):
    scene = _scene(refiner)
    with pytest.raises(ValueError, match="no outlier branch"):
        outlier_features(BayesianRefiner(radius=2, outlier_branch=False), *_inputs(), None, scene.delta, scene.counted)
    d, v, s = _inputs()
    with pytest.raises(ValueError, match="counted must be a bool mask"):
        outlier_features(refiner, d, v, s, None, d, torch.ones_like(d))
    with pytest.raises(ValueError, match="ground_truth"):
        outlier_features(refiner, d, v, s, None, d[0], torch.ones_like(d, dtype=torch.bool))
    with pytest.raises(ValueError, match="at least one scene"):
        tune_outlier_branch(refiner, [])
    with pytest.raises(ValueError, match="2 weights for 1 scenes"):
        tune_outlier_branch(refiner, [scene], [1.0, 1.0])
    empty = scene._replace(counted=torch.zeros_like(scene.counted))
    with pytest.raises(ValueError, match="scene 0 counts no pixel"):
        tune_outlier_branch(refiner, [empty])
    other = BayesianRefiner(radius=2, regression_channels=(48, 32))
    with pytest.raises(ValueError, match="scene 0 holds 96 feature channels, this refiner's outlier branch reads 88"):
        tune_outlier_branch(other, [scene])
    with pytest.raises(ValueError, match="no outlier branch"):
        tune_outlier_branch(BayesianRefiner(radius=2, outlier_branch=False), [scene])
    with pytest.raises(ValueError, match="epochs"):
        tune_outlier_branch(refiner, [scene], epochs=0)
    with pytest.raises(ValueError, match="scene weight"):
        tune_outlier_branch(refiner, [scene], [-1.0])


def _pair_and_pipeline():
    from kstereo.data.render import RenderConfig, render_scene
    from kstereo.inference import Selection, StereoPipeline

    torch.manual_seed(0)
    pair = render_scene(3, RenderConfig(height=40, width=64, min_disparity=2, max_disparity=10, supersample=1))
    return pair, StereoPipeline(BayesianRefiner(radius=2), 14, Selection(screen_calibration=None), levels=2)


def test_pair_features_count_the_screened_evaluable_pixels():
    from kstereo.evaluation.runner import evaluable_ground_truth

    pair, pipe = _pair_and_pipeline()
    scene = pair_features(pipe, pair)
    _, known = evaluable_ground_truth(pair, "pair", 14)
    stage = pipe.match(pair["left"][None], pair["right"][None], all_maps=True)
    torch.testing.assert_close(scene.counted, known & pipe.candidates(stage))
    assert 0 < int(scene.counted.sum()) < known.numel()
    assert not scene.outlier[~scene.counted].any()
    d, _ = pipe.predict(stage, everywhere=True)
    torch.testing.assert_close(scene.disparity, d, rtol=0, atol=1e-5)


def test_pair_features_refuse_a_calibrated_selection():
    from kstereo.inference import Selection, StereoPipeline
    from kstereo.inference.selection import ScreenCalibration

    pair, _ = _pair_and_pipeline()
    calibration = ScreenCalibration(("logit", "near_edge"), (1.0, 2.0), 0.0, 2, 0.0, 0, 1)
    pipe = StereoPipeline(BayesianRefiner(radius=2), 14, Selection(screen_calibration=calibration), levels=2)
    with pytest.raises(ValueError, match="hard screens"):
        pair_features(pipe, pair)


def test_branch_state_writes_loadable_tuned_weights(tmp_path, refiner):
    from kstereo.inference.weights import load_refiner, save_weights

    scene = _scene(refiner)
    tuned = tune_outlier_branch(refiner, [scene], epochs=3, lr=1e-2)
    source = tmp_path / "start.pt"
    torch.save({"model": {"radius": 2}, "state_dict": refiner.state_dict(), "meta": {}}, source)
    path = save_weights(source, tmp_path / "tuned.pt", state_changes=branch_state(tuned))
    loaded, _ = load_refiner(path)
    d, v, s = _inputs()
    torch.testing.assert_close(loaded.predict(d, v, s).p_out, tuned.predict(d, v, s).p_out)
    assert set(branch_state(tuned)) == {k for k in refiner.state_dict() if k.startswith(("outlier.", "head."))}
