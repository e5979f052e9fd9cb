"""The LightningModule that adapts a refiner to unlabelled pairs, and its per-epoch report."""

from __future__ import annotations

import copy
import logging
import math
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import lightning as L
import torch

from kstereo.losses.self_supervised import PhotometricZNCCLoss, PosteriorPull, photometric_zncc_cost
from kstereo.models import BayesianRefiner

__all__ = ["AdaptationModule", "AdaptationReport", "adapted_names", "plot_adaptation_curves"]

log = logging.getLogger("kstereo.adapt.epochs")

#: the per-epoch record's fields
EPOCH_FIELDS = ("epoch", "train_loss", "photometric", "pull", "val_photometric", "val_shift", "seconds")


def adapted_names(refiner: BayesianRefiner, prefixes: Sequence[str]) -> list[str]:
    """The parameters adaptation trains: those under ``prefixes`` (e.g. ``"regression"``), the
    variational scales (``*_rho``) excepted (single-pass prediction reads the means alone).

    Example:
        >>> names = adapted_names(BayesianRefiner(), ["regression"])
        >>> names[0], any(n.endswith("_rho") for n in names), len(names)
        ('regression.0.weight', False, 6)
    """
    names = [
        n
        for n, _ in refiner.named_parameters()
        if any(n.startswith(p + ".") for p in prefixes) and not n.endswith("_rho")
    ]
    if not names:
        raise ValueError(f"no refiner parameters under {list(prefixes)} (its parts: stem, context, shared, regression, "
                         "outlier, head)")  # fmt: skip
    return names


class AdaptationModule(L.LightningModule):
    r"""Self-supervised adaptation of a refiner's regression: photometric ZNCC + a pull to the start.

    Loss per step: :class:`~kstereo.losses.self_supervised.PhotometricZNCCLoss` of the refined
    disparity ``d_raw + delta`` on the pixels whose raw maps agree left-right and whose
    ``p_out`` before adapting is at most ``max_p_out``, plus ``pull_weight`` times
    :class:`~kstereo.losses.self_supervised.PosteriorPull` (L2-SP toward the starting weights,
    the shipped posterior's means, at scale ``pull_scale``).

    Only the parameters of :func:`adapted_names` (by default the regression branch after the
    shared layers) train, and the refiner stays in its single-pass mode (dropout flattened,
    variational means). The branch's input (the shared features) is then fixed, so batches
    carry it precomputed (:class:`~kstereo.adaptation.data.AdaptationData`), and the outlier
    branch, which reads the shared features and not ``delta``, is untouched: ``p_out`` keeps
    its calibration, apart from the ``|delta|`` term of an evidence calibration.

    Args:
        refiner: the refiner to adapt (a copy is trained).
        train: parameter-name prefixes to adapt (:func:`adapted_names`).
        lr: Adam's learning rate.
        max_p_out: the pixels the photometric term counts (``p_out`` before adapting).
        window, symmetric, interpolation: the photometric term's settings.
        pull_weight, pull_scale: the pull's weight and :math:`s` (:func:`~kstereo.losses.self_supervised.l2_sp`).
    """

    def __init__(
        self,
        refiner: BayesianRefiner,
        train: Sequence[str] = ("regression",),
        lr: float = 2e-3,
        max_p_out: float = 0.5,
        window: int = 7,
        symmetric: bool = False,
        interpolation: str = "lanczos",
        pull_weight: float = 1e-3,
        pull_scale: float = 0.1,
    ) -> None:
        super().__init__()
        self.save_hyperparameters(ignore=["refiner"])
        self.refiner = copy.deepcopy(refiner).eval()
        self.names = adapted_names(self.refiner, list(train))
        for name, param in self.refiner.named_parameters():
            param.requires_grad_(name in self.names)
        self.pull = PosteriorPull(self.refiner, pull_scale, self.names)
        self.photometric = PhotometricZNCCLoss(window, symmetric, occlusion=True, interpolation=interpolation)
        self._val = torch.zeros(3, dtype=torch.float64)
        self._shifts: list[torch.Tensor] = []

    def train(self, mode: bool = True) -> AdaptationModule:
        super().train(mode)
        self.refiner.eval()  # always single pass: dropout flattened, variational means
        return self

    def delta(self, shared: torch.Tensor) -> torch.Tensor:
        """The regression's ``delta`` from the shared features."""
        if self.names and not all(n.startswith("regression.") for n in self.names):
            raise ValueError("batches carry the shared features: only regression parameters can adapt")
        return self.refiner.regression(shared.float())

    def _mask(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        return batch["lr_ok"].bool() & (batch["p_out"] <= self.hparams.max_p_out)

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        disparity = batch["d_raw"] + self.delta(batch["shared"])
        photometric = self.photometric(batch["left"], batch["right"], disparity, self._mask(batch))
        pull = self.pull(self.refiner)
        loss = photometric + self.hparams.pull_weight * pull
        size = batch["d_raw"].shape[0]
        self.log_dict({"train/photometric": photometric.detach(), "train/pull": pull.detach()}, batch_size=size,
                      on_step=False, on_epoch=True)  # fmt: skip
        self.log("train/loss", loss.detach(), prog_bar=True, batch_size=size, on_step=True, on_epoch=True)
        return loss

    def on_validation_epoch_start(self) -> None:
        self._val = torch.zeros(3, dtype=torch.float64)
        self._shifts = []

    @torch.no_grad()
    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        # the photometric cost of the pixels the map validated before adapting, whole frames
        delta = self.delta(batch["shared"])
        chosen = batch["validated"].bool() & batch["lr_ok"].bool()
        hp = self.hparams
        cost, valid = photometric_zncc_cost(batch["left"], batch["right"], batch["d_raw"] + delta, hp.window, chosen,
                                            hp.symmetric, True, hp.interpolation)  # fmt: skip
        self._val += torch.tensor([float(cost[valid].sum()), float(valid.sum()), 1.0], dtype=torch.float64)
        if chosen.any():
            self._shifts.append((delta - batch["delta"])[chosen].float())

    def on_validation_epoch_end(self) -> None:
        total, count, _ = self._val.tolist()
        shifts = torch.cat(self._shifts) if self._shifts else torch.zeros(1)
        self.log("val/photometric", total / max(count, 1.0), prog_bar=True)
        self.log("val/shift", float(shifts.median()), prog_bar=False)

    @torch.no_grad()
    def watched(self, records: Sequence[Mapping[str, torch.Tensor]]) -> float:
        """The validation's figure (photometric cost of the pixels validated before adapting, whose
        raw maps agree left-right) of the refiner as it is now, over prepared records."""
        self.on_validation_epoch_start()
        for record in records:
            keys = ("left", "right", "d_raw", "shared", "p_out", "lr_ok", "validated", "delta")
            self.validation_step({key: record[key][None] for key in keys}, 0)
        total, count, _ = self._val.tolist()
        return total / max(count, 1.0)

    def configure_optimizers(self):
        params = [p for p in self.refiner.parameters() if p.requires_grad]
        return torch.optim.Adam(params, lr=self.hparams.lr)

    def adapted_state(self) -> dict[str, torch.Tensor]:
        """The adapted tensors by state-dict name (float32, CPU)."""
        state = self.refiner.state_dict()
        return {n: state[n].detach().float().cpu() for n in self.names}


class AdaptationReport(L.Callback):
    """One line per epoch (training loss, photometric and pull terms, the watched frames' photometric
    cost and median shift of ``delta``, seconds) on stderr and in ``run_dir/adapt.log``; the
    records travel in checkpoints, so a resumed run keeps its whole history.

    Args:
        run_dir: where ``adapt.log`` goes.
        echo: also write the lines to stderr (off a terminal, where no progress bar draws).
    """

    def __init__(self, run_dir: str | Path, echo: bool = True) -> None:
        self.run_dir, self.echo = Path(run_dir), echo
        self.history: list[dict[str, float]] = []
        self._start = 0.0
        self._val: dict[str, float] = {}

    def state_dict(self) -> dict[str, Any]:
        return {"history": [dict(row) for row in self.history]}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.history = [dict(row) for row in state_dict.get("history", [])]

    def _say(self, line: str) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        with open(self.run_dir / "adapt.log", "a", encoding="utf-8") as handle:
            handle.write(line + "\n")
        if self.echo:
            print(line, file=sys.stderr, flush=True)

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._start = time.perf_counter()

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        found = trainer.callback_metrics
        self._val = {f: float(found[k]) for k, f in (("val/photometric", "val_photometric"), ("val/shift", "val_shift"))
                     if k in found}  # fmt: skip

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        found = trainer.callback_metrics
        row = dict.fromkeys(EPOCH_FIELDS, math.nan)
        for key, field in (("train/loss_epoch", "train_loss"), ("train/photometric", "photometric"),
                           ("train/pull", "pull")):  # fmt: skip
            if key in found:
                row[field] = float(found[key])
        row.update(self._val, epoch=float(trainer.current_epoch), seconds=time.perf_counter() - self._start)
        self.history.append(row)
        self._say(
            f"epoch {int(row['epoch']) + 1}/{trainer.max_epochs}: loss {row['train_loss']:.5f} "
            f"(photometric {row['photometric']:.5f}, pull {row['pull']:.4f}); watched frames: photometric "
            f"{row['val_photometric']:.5f}, median shift {row['val_shift']:+.4f} px; {row['seconds']:.0f} s"
        )


def plot_adaptation_curves(
    history: Sequence[Mapping[str, float]], before: float | None, path: str | Path
) -> Path | None:
    """Training loss and the watched frames' photometric cost against the epoch (PNG, atomic).

    ``before`` is the watched cost before adapting (:meth:`AdaptationModule.watched`, drawn at
    epoch 0; ``None``: not drawn). Returns ``None`` when there is nothing to plot or matplotlib
    is missing.

    Example:
        >>> import tempfile
        >>> rows = [{"epoch": e, "train_loss": 0.2 - e / 100, "val_photometric": 0.1, "val_shift": -0.01}
        ...         for e in range(3)]
        >>> plot_adaptation_curves(rows, 0.11, Path(tempfile.mkdtemp()) / "c.png").stat().st_size > 0
        True
    """
    if not history:
        return None
    try:
        from matplotlib.figure import Figure
    except ImportError:
        return None
    from kstereo.core.files import atomic_write

    epochs = [row["epoch"] + 1 for row in history]
    figure = Figure(figsize=(9, 3.2), layout="constrained")
    axes = figure.subplots(1, 3)
    axes[0].plot(epochs, [row["train_loss"] for row in history], marker="o")
    axes[0].set(title="training loss", xlabel="epoch")
    watched = [row["val_photometric"] for row in history]
    axes[1].plot(([0] if before is not None else []) + epochs, ([before] if before is not None else []) + watched,
                 marker="o")  # fmt: skip
    axes[1].set(title="photometric cost, validated pixels", xlabel="epoch")
    axes[2].plot([0, *epochs], [0.0, *[row["val_shift"] for row in history]], marker="o")
    axes[2].set(title="median change of delta (px)", xlabel="epoch")
    path = Path(path)
    with atomic_write(path) as tmp:
        figure.savefig(tmp, dpi=100)
    return path
