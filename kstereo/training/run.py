"""Hydra entry point: compose the config, build data, model and trainer, fit (or resume)."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger("kstereo.train")
CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")


def draws_progress_bar(cfg: DictConfig) -> bool:
    """Whether the rich progress bar is on: asked for, and both output streams are terminals.

    Rich draws on stdout; the epoch lines go to stderr whenever it does not draw.
    """
    return bool(cfg.trainer.get("enable_progress_bar", True)) and sys.stdout.isatty() and sys.stderr.isatty()


def _callbacks(run_dir: Path, bar: bool, average_from: int | None = None) -> list:
    from lightning.pytorch.callbacks import LearningRateMonitor, ModelCheckpoint, RichProgressBar

    from kstereo.training.callbacks import EpochReport, TailWeightAveraging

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
        EpochReport(run_dir, echo=not bar),
    ]
    if average_from is not None:
        callbacks.append(TailWeightAveraging(average_from))
    return [*callbacks, RichProgressBar()] if bar else callbacks


def build(cfg: DictConfig):
    """Instantiate (datamodule, module, trainer) from a composed config; nothing is rendered yet."""
    import lightning as L

    from kstereo.training.checkpoint import AtomicCheckpointIO

    missing = sorted(OmegaConf.missing_keys(cfg))
    if missing:  # instantiate would silently drop them and take the code's defaults
        raise ValueError(
            f"set {', '.join(missing)} on the command line (e.g. {missing[0]}=...): the config leaves it ???"
        )
    L.seed_everything(cfg.seed, workers=True)
    datamodule = hydra.utils.instantiate(cfg.data)
    module = hydra.utils.instantiate(cfg.model, _convert_="all")
    run_dir = Path(cfg.run_dir)
    bar = draws_progress_bar(cfg)
    logger = L.pytorch.loggers.CSVLogger(run_dir, name="logs", version="")
    trainer = hydra.utils.instantiate(
        cfg.trainer,
        callbacks=_callbacks(run_dir, bar, cfg.get("average_weights_from")),
        logger=logger,
        plugins=[AtomicCheckpointIO()],
        default_root_dir=str(run_dir),
        enable_progress_bar=bar,  # off a terminal Lightning's default bar would print only its last frame
    )
    return datamodule, module, trainer


def train(cfg: DictConfig) -> dict[str, float]:
    """Build from ``cfg`` and fit (or resume from ``cfg.ckpt_path``); the final logged metrics."""
    from kstereo.training.quiet import quiet_lightning

    with quiet_lightning():
        return _fit(cfg)


def _fit(cfg: DictConfig) -> dict[str, float]:
    from kstereo.benchmarks.roofline import refiner_macs_per_pixel
    from kstereo.training.checkpoint import check_checkpoint
    from kstereo.training.outcome import finish_run

    datamodule, module, trainer = build(cfg)
    counts = module.model.parameter_counts()
    # in place of Lightning's model summary (off in trainer/default.yaml), whose FLOPs read 0
    # without an example input, and would hold for one input size only
    log.info(
        "refiner parameters: %d point + %d variational extra = %d; %.0f multiply-adds a pixel",
        counts["point"],
        counts["variational_extra"],
        sum(counts.values()),
        refiner_macs_per_pixel(module.model),
    )
    ckpt = cfg.get("ckpt_path")
    if ckpt:
        check_checkpoint(ckpt, module)
    trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt)
    finish_run(trainer, cfg, _command_line())
    return {k: float(v) for k, v in trainer.callback_metrics.items()}


def _command_line() -> str:
    """The command that started this process, as a user would type it (``python -m kstereo.train ...``)."""
    from kstereo.core.report_lines import shell_command

    program = "python -m kstereo.train" if Path(sys.argv[0]).name in ("train.py", "__main__.py") else sys.argv[0]
    return " ".join([program, *(shell_command(word) for word in sys.argv[1:])])


def _one_line(err: BaseException) -> str | None:
    """The one-line report of a user error (bad config, data or checkpoint), or None."""
    from hydra.errors import ConfigCompositionException, InstantiationException, MissingConfigException
    from omegaconf.errors import OmegaConfBaseException

    from kstereo.data.io import DataError
    from kstereo.training.checkpoint import CheckpointError

    if isinstance(err, (ConfigCompositionException, MissingConfigException)):
        return f"configuration error: {err}. List the options with --help."
    if isinstance(err, InstantiationException):
        cause = err.__cause__ or err
        return _one_line(cause) if cause is not err else f"{type(err).__name__}: {err}"
    if isinstance(err, OmegaConfBaseException):
        return f"configuration error: {str(err).splitlines()[0]}"
    if isinstance(err, (DataError, CheckpointError, ValueError, TypeError)):
        return str(err).splitlines()[0] if str(err) else type(err).__name__
    return None


@hydra.main(config_path=CONFIG_DIR, config_name="train", version_base="1.3")
def _hydra_main(cfg: DictConfig) -> None:
    try:
        train(cfg)
    except Exception as err:
        # Hydra would print its own frames and exit 1: report user errors in one line instead
        message = _one_line(err)
        if message is None:
            raise
        print(f"kstereo.train: {message}", file=sys.stderr)
        raise SystemExit(2) from None


def main() -> int:
    """Run Hydra; configuration, data and checkpoint errors end in one line with the cause, exit 2."""
    try:
        _hydra_main()
    except SystemExit as stop:
        return int(stop.code or 0)
    except Exception as err:
        message = _one_line(err)
        if message is None:
            raise
        print(f"kstereo.train: {message}", file=sys.stderr)
        return 2
    return 0
