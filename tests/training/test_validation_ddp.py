"""Validation under DDP: the figures of two CPU processes equal those of one."""

import lightning as L
import pytest
import torch

from kstereo.data.datamodule import StereoDataModule
from kstereo.training import RefinerModule


def _validate(module: RefinerModule, datamodule: StereoDataModule, **trainer) -> dict:
    run = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, enable_checkpointing=False, **trainer)
    return run.validate(module, datamodule, verbose=False)[0]


@pytest.mark.slow
def test_validation_under_ddp_logs_the_one_process_figures(quick_cache):
    """Three validation scenes on two gloo processes: the sampler repeats one scene to even
    the shards, and each scene still counts once; the screens of the pipeline's selection
    (discontinuities, peak margin, full search) read the records' maps on every process."""
    datamodule = StereoDataModule(
        cache_dir=quick_cache, train_scenes=1, val_scenes=3, height=120, width=160, max_disparity=48, crop=48
    )
    torch.manual_seed(0)
    module = RefinerModule(model={"radius": 3}, pixels_per_epoch=1.0, threshold=0.5)
    one = _validate(module, datamodule, devices=1)
    two = _validate(module, datamodule, devices=2, strategy="ddp_spawn")
    assert 0 < one["val/density"] < 1 and one["val/mae_validated"] > 0
    assert two == one
