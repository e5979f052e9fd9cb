"""kstereo.training.module: the loss, its guards, the validation sums, pixels_per_epoch."""

from types import SimpleNamespace

import pytest
import torch

from kstereo.training import RefinerModule
from kstereo.training.module import pixels_per_epoch_of

N = 512 * 96 * 96


def test_loss_finite_on_constant_images_and_all_outliers(constant_batch):
    module = RefinerModule(model={"radius": 3}, pixels_per_epoch=N)
    b = constant_batch(2, 24, d_raw=10.0, disparity=60.0)
    for epoch in (0, 5, 50):
        terms = module.loss_terms(b, epoch)
        assert all(torch.isfinite(v) for v in terms.values())
    b["valid"][:] = False
    assert torch.isfinite(module.loss_terms(b, 0)["loss"])


def test_nonfinite_loss_is_skipped_then_stops(constant_batch):
    module = RefinerModule(model={"radius": 3}, max_bad_steps=2, pixels_per_epoch=N)
    batch = constant_batch(1, 16, d_raw=5.0, disparity=5.0)
    with torch.no_grad():
        module.model.regression[-1].weight_mu.fill_(float("nan"))
    module.log = lambda *a, **k: None  # no trainer attached
    module.log_dict = lambda *a, **k: None
    assert module.training_step(batch, 0) is None and module.training_step(batch, 1) is None
    with pytest.raises(RuntimeError, match="not finite for 3 consecutive steps"):
        module.training_step(batch, 2)


SCREENS_OFF = {"discontinuity_margin": 0, "min_peak_margin": 0.0, "min_full_search_margin": None}


def test_validation_outside_a_trainer_needs_the_window_dependent_settings(constant_batch):
    # a reach of None is half the window, which only the data module knows
    module = RefinerModule(model={"radius": 3}, selection={"discontinuity_margin": 0, "full_search_reach": None}).eval()
    with pytest.raises(ValueError, match="does not know the matcher's window.*full_search_reach"):
        _validate(module, [constant_batch(1, 16, d_raw=5.0, disparity=5.5)])


def _validate(module, batches) -> dict:
    """The metrics one validation epoch over ``batches`` logs."""
    logged = {}
    module.log_dict = lambda values, **_: logged.update(values)
    module.log = lambda *_, **__: None
    with torch.no_grad():
        module.on_validation_epoch_start()
        for i, batch in enumerate(batches):
            module.validation_step(batch, i)
        module.on_validation_epoch_end()
    return logged


def test_validation_selects_as_the_pipeline_does(constant_batch):
    """The validated metrics use the pipeline's Selection: screens included, not p_out alone."""
    from kstereo.inference.selection import Selection

    batch = constant_batch(2, 32, d_raw=5.0, disparity=5.5)
    batch["d_raw"][:, :, :, 16:] = 9.0  # a raw step: the discontinuity margin refuses pixels
    batch["disparity"][:, :, :, 16:] = 9.5
    batch["peak_margin"] = torch.full_like(batch["d_raw"], 0.5)
    batch["peak_margin"][..., :4, :] = 0.1  # ambiguous rows
    batch["full_search_margin"] = torch.full_like(batch["d_raw"], 0.3)
    batch["full_search_margin"][..., -3:, :] = -0.2  # beaten rows
    explicit = {"discontinuity_margin": 3, "min_peak_margin": 0.2, "full_search_reach": 3}
    module = RefinerModule(model={"radius": 3}, threshold=1.0, selection=explicit).eval()
    p_out = module.model.predict(batch["d_raw"], batch["cost_volume"], batch["support"]).p_out
    maps = {k: batch[k] for k in ("peak_margin", "full_search_margin")}
    expected = Selection(threshold=1.0, **explicit).validated(p_out, batch["d_raw"], 7, **maps)
    logged = _validate(module, [batch])
    assert 0 < expected.float().mean() < 1
    assert logged["val/density"] == pytest.approx(float(expected.float().mean()))
    plain = _validate(RefinerModule(model={"radius": 3}, threshold=1.0, selection=SCREENS_OFF).eval(), [batch])
    assert plain["val/density"] == 1.0


def test_validation_without_the_maps_a_screen_reads_is_one_clear_error(constant_batch):
    screens = {"discontinuity_margin": 0, "min_peak_margin": 0.2, "full_search_reach": 0}
    module = RefinerModule(model={"radius": 3}, selection=screens).eval()
    with pytest.raises(ValueError, match="no 'peak_margin'.*model.selection"):
        _validate(module, [constant_batch(1, 16, d_raw=5.0, disparity=5.5)])
    with pytest.raises(ValueError, match="model.selection: .*unexpected keyword"):
        RefinerModule(model={"radius": 3}, selection={"margin": 3})


def test_validation_counts_a_repeated_record_once(constant_batch):
    """A distributed sampler pads its shards by repeating records: each index counts once."""
    module = RefinerModule(model={"radius": 3}, selection=SCREENS_OFF).eval()
    first, second = (constant_batch(1, 16, d_raw=5.0, disparity=d) for d in (5.5, 7.0))
    first["index"], second["index"] = torch.tensor([0]), torch.tensor([1])
    once = _validate(module, [first, second])
    repeated = _validate(module, [first, second, first])
    assert repeated["val/mae_all"] == once["val/mae_all"] and once["val/mae_all"] > 0


def test_validation_inlier_ratio_counts_images_not_batches(constant_batch):
    module = RefinerModule(model={"radius": 3}, selection=SCREENS_OFF).eval()
    batch = constant_batch(3, 16, d_raw=5.0, disparity=5.5)
    logged = {}
    module.log_dict = lambda values, **_: logged.update(values)
    module.log = lambda *_, **__: None
    with torch.no_grad():
        module.on_validation_epoch_start()
        module.validation_step(batch, 0)  # one batch of three images
        module.on_validation_epoch_end()
        p_out = module.model(batch["d_raw"], batch["cost_volume"], batch["support"]).p_out
    assert abs(logged["val/inlier_ratio"] - float((1 - p_out).mean())) < 1e-6


def test_pixels_per_epoch_taken_from_the_datamodule_at_fit():
    module = RefinerModule(model={"radius": 3})
    module.trainer = SimpleNamespace(datamodule=SimpleNamespace(samples=16, crop=48))
    module.setup("fit")
    assert module.pixels_per_epoch == module.hparams.pixels_per_epoch == 16 * 48**2
    assert module.hparams_initial.pixels_per_epoch == 16 * 48**2  # what hparams.yaml records
    assert module.hparams.sigma_in == 0.25  # the other hyper-parameters are kept


def test_pixels_per_epoch_given_is_kept():
    module = RefinerModule(model={"radius": 3}, pixels_per_epoch=1000)
    module.trainer = SimpleNamespace(datamodule=SimpleNamespace(samples=16, crop=48))
    module.setup("fit")
    assert module.pixels_per_epoch == 1000


def test_pixels_per_epoch_unknown_is_one_clear_error(constant_batch):
    module = RefinerModule(model={"radius": 3})
    with pytest.raises(RuntimeError, match="pixels_per_epoch is unknown"):
        module.loss_terms(constant_batch(1, 16, d_raw=5.0, disparity=5.0), 0)
    module.trainer = SimpleNamespace(datamodule=None)
    with pytest.raises(ValueError, match="set model.pixels_per_epoch"):
        module.setup("fit")
    with pytest.raises(ValueError, match="pixels_per_epoch must be > 0"):
        RefinerModule(pixels_per_epoch=0)


def test_pixels_per_epoch_of_stereo_datamodule(tmp_path):
    from kstereo.data.datamodule import StereoDataModule

    dm = StereoDataModule(cache_dir=str(tmp_path), crop=32, samples_per_epoch=10)
    assert pixels_per_epoch_of(dm) == 10 * 32**2
    assert not any(tmp_path.iterdir())  # nothing rendered on construction


@pytest.mark.parametrize("outlier_branch", [True, False])
def test_loss_terms_bit_identical_to_the_inline_objective(outlier_branch):
    """The objective moved to kstereo.losses.AdaptiveMixtureLoss: the module's loss and its
    gradients are those of the code it replaced (NLL, schedules and reward built here)."""
    from kstereo.losses import InlierReward, MixtureSigmaNLL, SigmaSchedule

    module = RefinerModule(model={"radius": 3, "outlier_branch": outlier_branch}, pixels_per_epoch=N)
    g = torch.Generator().manual_seed(3)
    batch = {
        "d_raw": torch.randint(0, 30, (2, 1, 24, 24), generator=g).float(),
        "cost_volume": torch.rand(2, 7, 24, 24, generator=g) * 2 - 1,
        "support": (torch.rand(2, 7, 24, 24, generator=g) > 0.1).float(),
        "valid": torch.rand(2, 1, 24, 24, generator=g) > 0.2,
    }
    batch["disparity"] = batch["d_raw"] + torch.randn(2, 1, 24, 24, generator=g)
    nll_fn, reward_fn = MixtureSigmaNLL(0.25, 8.0, 4.0), InlierReward(2.0, 3, 15)
    sched_in, sched_out = SigmaSchedule(1.0, 0.25, 3, 15), SigmaSchedule(1.0, 8.0, 3, 15)
    for epoch in (0, 4, 9, 20):
        torch.manual_seed(epoch)  # the same dropout and weight samples in both passes
        out = module.model(batch["d_raw"], batch["cost_volume"], batch["support"])
        sigma_in = sched_in(epoch)
        sigma_out = sched_out(epoch) if outlier_branch else sigma_in
        nll = nll_fn(out.disparity, out.p_out, batch["disparity"], batch["valid"], sigma_in, sigma_out)
        kl, prior = module.model.kl().to(nll) / N, module.model.prior_l2().to(nll) / N
        reward = reward_fn(out.p_out, epoch, batch["valid"].to(out.p_out)) if outlier_branch else nll * 0
        want = nll + kl + prior + reward
        want_grads = torch.autograd.grad(want, list(module.model.parameters()), allow_unused=True)
        torch.manual_seed(epoch)
        got = module.loss_terms(batch, epoch)["loss"]
        got_grads = torch.autograd.grad(got, list(module.model.parameters()), allow_unused=True)
        assert torch.equal(got, want), epoch
        for a, b in zip(got_grads, want_grads, strict=True):
            assert (a is None and b is None) or torch.equal(a, b)
