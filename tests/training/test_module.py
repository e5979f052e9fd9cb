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


def test_validation_inlier_ratio_counts_images_not_batches(constant_batch):
    module = RefinerModule(model={"radius": 3}).eval()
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
