"""Lightning callbacks: a run that reports itself, on a terminal or not, and the weight averaging of its tail."""

from __future__ import annotations

import logging
import math
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.pytorch.callbacks import WeightAveraging

from kstereo.training.report import EPOCH_FIELDS, format_epoch, plot_learning_curves

__all__ = ["CURVES_FILE", "LOG_FILE", "EpochReport", "TailWeightAveraging"]

LOG_FILE = "run.log"
CURVES_FILE = "learning_curves.png"
# Hydra's own log format, so that both writers of run.log read alike
LOG_FORMAT = "[%(asctime)s][%(name)s][%(levelname)s] - %(message)s"
# logged metric -> field of the epoch record
TRAIN_METRICS = {"schedule/sigma_in": "sigma_in", "schedule/sigma_out": "sigma_out"}
VAL_METRICS = {"val/mae_validated": "val_mae", "val/density": "density"}

log = logging.getLogger("kstereo.train.epochs")


def _metrics(trainer: L.Trainer, names: Mapping[str, str]) -> dict[str, float]:
    found = trainer.callback_metrics
    return {field: float(found[key]) for key, field in names.items() if key in found}


class EpochReport(L.Callback):
    """One line per epoch in ``run_dir/run.log`` (and on stderr), learning curves at the end.

    The line holds the epoch's mean training loss, the validated MAE and density of its
    validation, the scheduled sigma_in / sigma_out and the seconds the epoch took
    (validation included). Lightning's progress bar only draws on a terminal: elsewhere (a
    ``nohup`` job, a cluster, CI) these lines are what shows that training advances. At the
    end of fitting, and when it is interrupted, ``run_dir/learning_curves.png`` plots the
    epochs so far. The records travel in checkpoints, so a resumed run plots its whole
    history. Only the global-zero process writes.

    Args:
        run_dir: the run folder.
        echo: also write the lines to stderr; ``None``: when stderr is not a terminal.
        plot: write ``learning_curves.png``.
    """

    def __init__(self, run_dir: str | Path, echo: bool | None = None, plot: bool = True) -> None:
        self.run_dir = Path(run_dir)
        self.echo = echo
        self.plot = plot
        self.history: list[dict[str, float]] = []
        self._handlers: list[logging.Handler] = []
        self._loss_sum, self._batches, self._start = torch.zeros(()), 0, 0.0
        self._val: dict[str, float] = {}

    def state_dict(self) -> dict[str, Any]:
        return {"history": [dict(row) for row in self.history]}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.history = [dict(row) for row in state_dict.get("history", [])]

    def _open(self) -> None:
        """Attach run.log (and stderr) to the epoch logger, apart from the loggers above it."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        handlers: list[logging.Handler] = [logging.FileHandler(self.run_dir / LOG_FILE, encoding="utf-8")]
        if self.echo if self.echo is not None else not sys.stderr.isatty():
            handlers.append(logging.StreamHandler(sys.stderr))
        for handler in handlers:
            handler.setFormatter(logging.Formatter(LOG_FORMAT))
            log.addHandler(handler)
        # not propagated: Hydra's handlers would print every line a second time, on stdout
        log.propagate = False
        log.setLevel(logging.INFO)
        self._handlers = handlers

    def _close(self) -> None:
        for handler in self._handlers:
            log.removeHandler(handler)
            handler.close()
        if self._handlers:
            log.propagate = True
        self._handlers = []

    def _say(self, message: str, *args: Any) -> None:
        if self._handlers:
            log.info(message, *args)

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.is_global_zero:
            self._open()

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._loss_sum, self._batches, self._val = torch.zeros(()), 0, {}
        self._start = time.perf_counter()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        loss = outputs.get("loss") if isinstance(outputs, Mapping) else outputs
        if isinstance(loss, torch.Tensor):  # None: the module skipped a non-finite batch
            # summed on the loss's device: no host sync per step
            self._loss_sum = self._loss_sum.to(loss.device) + loss.detach()
            self._batches += 1

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not trainer.sanity_checking:
            self._val = _metrics(trainer, VAL_METRICS)

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        # runs before the checkpoint callbacks (Lightning calls them last): the row is saved
        row = dict.fromkeys(EPOCH_FIELDS, math.nan)
        row.update(_metrics(trainer, TRAIN_METRICS), **self._val)
        row["epoch"] = float(trainer.current_epoch)
        if self._batches:
            row["train_loss"] = float(self._loss_sum) / self._batches
        row["seconds"] = time.perf_counter() - self._start
        self.history.append(row)
        self._say("%s", format_epoch(row, trainer.max_epochs))

    def _write_curves(self) -> None:
        if self.plot and self._handlers:
            path = plot_learning_curves(self.history, self.run_dir / CURVES_FILE)
            if path is not None:
                self._say("learning curves: %s", path)

    def on_fit_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        scored = [row for row in self.history if math.isfinite(row["val_mae"])]
        if scored:
            best = min(scored, key=lambda row: row["val_mae"])
            self._say(
                "fit done: %d epochs, %.0f s; best val MAE %.4f px at epoch %d",
                len(self.history),
                sum(row["seconds"] for row in self.history),
                best["val_mae"],
                int(best["epoch"]),
            )
        self._write_curves()

    def on_exception(self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException) -> None:
        self._say("training interrupted in epoch %d (%s)", trainer.current_epoch, type(exception).__name__)
        self._write_curves()
        self._close()

    def teardown(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        self._close()


class TailWeightAveraging(WeightAveraging):
    """Stochastic weight averaging of the run's tail: the equal-weight mean of the weights after
    every optimiser step from epoch ``start_epoch`` on.

    The refiner's validated MAE and density swing from one epoch to the next long after the
    loss has settled (the outlier branch moves the ``p_out <= 0.05`` boundary), so the last
    epoch's weights are one draw from that spread; their average is not. Until the first
    update, validation and checkpoints see the live weights (Lightning's callback would swap
    in the untrained copy it starts from); from then on they see the average, which is what
    ``last.ckpt`` holds and what fitting ends with. A resumed run restores the average.

    Args:
        start_epoch: the first (zero-based) epoch whose steps are averaged; after the sigma
            schedule's transition (``e_f``), so only weights trained on the final loss count.

    Example:
        >>> trainer = L.Trainer(callbacks=[TailWeightAveraging(20)], max_epochs=40, logger=False)
        >>> [type(c).__name__ for c in trainer.callbacks if isinstance(c, WeightAveraging)]
        ['TailWeightAveraging']
    """

    def __init__(self, start_epoch: int) -> None:
        if isinstance(start_epoch, bool) or not isinstance(start_epoch, int) or start_epoch < 0:
            raise ValueError(f"average_weights_from={start_epoch!r} must be an epoch index >= 0 (or null: off)")
        super().__init__()
        self.start_epoch = start_epoch

    def _averaging(self) -> bool:
        return self._average_model is not None and int(self._average_model.n_averaged) > 0

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs, batch, batch_idx) -> None:
        if trainer.current_epoch >= self.start_epoch:  # the parent updates after every step (its should_update)
            super().on_train_batch_end(trainer, pl_module, outputs, batch, batch_idx)

    def on_validation_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._averaging():
            super().on_validation_epoch_start(trainer, pl_module)

    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._averaging():
            super().on_validation_epoch_end(trainer, pl_module)

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._averaging():
            super().on_train_end(trainer, pl_module)

    def on_save_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict[str, Any]) -> None:
        if self._averaging():
            super().on_save_checkpoint(trainer, pl_module, checkpoint)

    def on_load_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict[str, Any]) -> None:
        # a checkpoint from before the first averaged step holds no average: nothing to restore
        # (Lightning's callback would warn that the checkpoint was not made with it)
        if "current_model_state" in checkpoint:
            super().on_load_checkpoint(trainer, pl_module, checkpoint)
