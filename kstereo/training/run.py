"""Hydra entry point: compose the config, build data, model and trainer, fit (or resume)."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger("kstereo.train")
CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")

if not OmegaConf.has_resolver("eval"):
    OmegaConf.register_new_resolver("eval", eval)


def build(cfg: DictConfig):
    """Instantiate (datamodule, module, trainer) from a composed config."""
    import lightning as L
    from lightning.pytorch.callbacks import LearningRateMonitor, ModelCheckpoint, RichProgressBar

    from kstereo.training.checkpoint import AtomicCheckpointIO

    L.seed_everything(cfg.seed, workers=True)
    datamodule = hydra.utils.instantiate(cfg.data)
    module = hydra.utils.instantiate(cfg.model, _convert_="all")
    run_dir = Path(cfg.run_dir)
    callbacks = [
        # the best validated MAE, and separately the latest epoch: Lightning's save_last only
        # refreshes last.ckpt when the monitored value improves, which would break resuming
        ModelCheckpoint(
            dirpath=run_dir / "checkpoints", filename="best-{epoch:03d}", monitor="val/mae_validated", mode="min"
        ),
        ModelCheckpoint(
            dirpath=run_dir / "checkpoints",
            filename="last",
            save_top_k=1,
            every_n_epochs=1,
            enable_version_counter=False,
        ),
        LearningRateMonitor(logging_interval="epoch"),
    ]
    if cfg.trainer.get("enable_progress_bar", True) and sys.stderr.isatty():
        callbacks.append(RichProgressBar())
    logger = L.pytorch.loggers.CSVLogger(run_dir, name="logs", version="")
    trainer = hydra.utils.instantiate(
        cfg.trainer, callbacks=callbacks, logger=logger, plugins=[AtomicCheckpointIO()], default_root_dir=str(run_dir)
    )
    return datamodule, module, trainer


def train(cfg: DictConfig) -> dict[str, float]:
    from kstereo.training.checkpoint import check_checkpoint

    datamodule, module, trainer = build(cfg)
    counts = module.model.parameter_counts()
    log.info(
        "refiner parameters: %d point + %d variational extra = %d",
        counts["point"],
        counts["variational_extra"],
        sum(counts.values()),
    )
    ckpt = cfg.get("ckpt_path")
    if ckpt:
        check_checkpoint(ckpt, module)
    trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt)
    return {k: float(v) for k, v in trainer.callback_metrics.items()}


@hydra.main(config_path=CONFIG_DIR, config_name="train", version_base="1.3")
def _hydra_main(cfg: DictConfig) -> None:
    train(cfg)


def main() -> int:
    """Run Hydra; turn configuration and data errors into one line with the fix."""
    from hydra.errors import ConfigCompositionException, InstantiationException, MissingConfigException

    from kstereo.data.io import DataError
    from kstereo.training.checkpoint import CheckpointError

    try:
        _hydra_main()
    except (ConfigCompositionException, MissingConfigException) as err:
        print(f"kstereo.train: configuration error: {err}. List the options with --help.", file=sys.stderr)
        return 2
    except InstantiationException as err:
        cause = err.__cause__ or err
        print(f"kstereo.train: {type(cause).__name__}: {cause}", file=sys.stderr)
        return 2
    except (DataError, CheckpointError, ValueError) as err:
        print(f"kstereo.train: {err}", file=sys.stderr)
        return 2
    return 0
