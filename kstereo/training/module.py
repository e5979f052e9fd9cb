"""The LightningModule that trains :class:`~kstereo.models.BayesianRefiner`."""

from __future__ import annotations

import logging
from typing import Any

import lightning as L
import torch

from kstereo.core.checks import check_finite_number, check_probability
from kstereo.inference.selection import Selection
from kstereo.losses import AdaptiveMixtureLoss, InlierReward, MixtureSigmaNLL, SigmaSchedule
from kstereo.models import BayesianRefiner

__all__ = ["RefinerModule", "pixels_per_epoch_of"]

log = logging.getLogger(__name__)


def pixels_per_epoch_of(datamodule: Any) -> float:
    """Training pixels per epoch of a data module: ``samples_per_epoch * crop ** 2``.

    Args:
        datamodule: a :class:`~kstereo.data.datamodule.StereoDataModule` (its ``samples`` and
            ``crop``).

    Example:
        >>> from types import SimpleNamespace
        >>> pixels_per_epoch_of(SimpleNamespace(samples=512, crop=96))
        4718592.0
    """
    samples, crop = getattr(datamodule, "samples", None), getattr(datamodule, "crop", None)
    if samples is None or crop is None:
        raise ValueError(
            f"model.pixels_per_epoch is not set and cannot be derived from {type(datamodule).__name__} "
            "(it needs a data module with samples per epoch and a crop size): set model.pixels_per_epoch"
        )
    return float(samples * crop**2)


class RefinerModule(L.LightningModule):
    r"""Loss = mixture-sigma NLL + (KL + prior L2) / N + inlier reward, with the adaptive schedule.

    ``N`` is the number of ground-truth pixels in one epoch (``pixels_per_epoch``): the
    KL of the variational posterior and the negative log prior of the point weights are
    spread over the data they explain, the usual ELBO scaling per sample, a sample being a
    pixel. Left ``None``, it is taken from the trainer's data module when fitting starts
    (``samples_per_epoch * crop ** 2`` of :class:`~kstereo.data.datamodule.StereoDataModule`)
    and saved with the other hyper-parameters, so checkpoints and ``hparams.yaml`` hold the
    value used.

    Args:
        model: keyword arguments of :class:`BayesianRefiner`.
        sigma_in, sigma_out: final standard errors (px).
        sigma_0: their common starting value (px); ``None`` holds each at its final value from
            the start (the adaptive scheme ablated: ``+experiment=adaptive_fixed_sigma``).
        max_residual: clip of the NLL residual (px): gross mismatches of the matcher (the
            band at the left border without a match, wrong coarse levels) then train
            ``p_out`` but no longer drag the regression; ``None`` for eq. 6 as printed.
        e_t, e_f: the schedule's transition epochs.
        reward_weight: :math:`\lambda` of the inlier reward.
        reward_fading: ``1 - ramp`` (default) or the printed ``ramp``.
        lr, weight_decay: AdamW settings; the learning rate decays by cosine to ``lr_min``.
        pixels_per_epoch: ``N`` above, or ``None`` for the data module's.
        threshold: p_out threshold of the validated metrics.
        selection: the other settings of the validated metrics' selection, as keyword arguments
            of :class:`~kstereo.inference.selection.Selection` (``None``: its defaults). The
            validation selects as the pipeline does, so the checkpoint chosen by
            ``val/mae_validated`` is chosen on the map users get; the data module's validation
            records carry the maps the screens read.
        max_bad_steps: consecutive non-finite losses tolerated before training stops.

    Example:
        >>> module = RefinerModule(model={"radius": 3}, e_t=3, e_f=15, pixels_per_epoch=512 * 96 * 96)
        >>> sum(module.model.parameter_counts().values())
        24144
    """

    def __init__(
        self,
        model: dict[str, Any] | None = None,
        sigma_in: float = 0.25,
        sigma_out: float = 8.0,
        sigma_0: float | None = 1.0,
        max_residual: float | None = 4.0,
        e_t: float = 3,
        e_f: float = 15,
        reward_weight: float = 2.0,
        reward_fading: bool = True,
        lr: float = 3e-3,
        lr_min: float = 1e-4,
        weight_decay: float = 0.0,
        pixels_per_epoch: float | None = None,
        threshold: float = 0.05,
        max_bad_steps: int = 20,
        selection: dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        check_finite_number(lr, "lr", minimum=0.0, strict=True)
        if pixels_per_epoch is not None:
            check_finite_number(pixels_per_epoch, "pixels_per_epoch", minimum=0.0, strict=True)
        check_probability(threshold, "threshold")
        try:
            self.selection = Selection(threshold=threshold, **dict(selection or {}))
        except TypeError as err:
            raise ValueError(f"model.selection: {err}") from None
        self.model = BayesianRefiner(**(model or {}))
        # the schedule, the NLL and the reward, as any training loop can use them
        self.objective = AdaptiveMixtureLoss(
            sigma_in,
            sigma_out,
            sigma_0,
            e_t,
            e_f,
            reward_weight,
            reward_fading,
            max_residual,
            outlier_branch=self.model.has_outlier_branch,
        )
        self.bad_steps = 0

    @property
    def nll(self) -> MixtureSigmaNLL:
        return self.objective.nll

    @property
    def schedule_in(self) -> SigmaSchedule:
        return self.objective.schedule_in

    @property
    def schedule_out(self) -> SigmaSchedule:
        return self.objective.schedule_out

    @property
    def reward(self) -> InlierReward:
        return self.objective.reward

    def setup(self, stage: str) -> None:
        """Take ``pixels_per_epoch`` from the data module when it was left ``None``."""
        if self.hparams.pixels_per_epoch is None and stage == "fit":
            n = pixels_per_epoch_of(self.trainer.datamodule)
            # saved through the public API so that hparams.yaml and checkpoints record it
            self.save_hyperparameters({**self.hparams, "pixels_per_epoch": n})

    @property
    def pixels_per_epoch(self) -> float:
        """``N`` of the KL and prior terms; an error if it is neither given nor fitted yet."""
        n = self.hparams.pixels_per_epoch
        if n is None:
            raise RuntimeError(
                "RefinerModule.pixels_per_epoch is unknown: pass pixels_per_epoch=..., or fit with a "
                "data module (it is then samples_per_epoch * crop ** 2)"
            )
        return n

    def forward(
        self, d_raw: torch.Tensor, cost_volume: torch.Tensor, support: torch.Tensor, cues: torch.Tensor | None = None
    ):
        return self.model(d_raw, cost_volume, support, cues)

    def _inputs(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        """The refiner's inputs of a batch: the matcher's outputs and, for a cue refiner, its cues."""
        inputs = (batch["d_raw"], batch["cost_volume"], batch["support"])
        if not self.model.cue_channels:
            return inputs
        if "cues" not in batch:
            raise ValueError(
                f"model.model.cue_channels={self.model.cue_channels} but the batches carry no cues: set data.cues=true"
            )
        return (*inputs, batch["cues"])

    def sigmas(self, epoch: float) -> tuple[float, float]:
        """(sigma_in, sigma_out) at ``epoch``; without the outlier branch both are sigma_in-scheduled."""
        return self.objective.sigmas(epoch)

    def loss_terms(self, batch: dict[str, torch.Tensor], epoch: float) -> dict[str, torch.Tensor]:
        out = self.model(*self._inputs(batch))
        terms = self.objective(out.disparity, out.p_out, batch["disparity"], epoch, batch["valid"])
        nll, reward = terms["nll"], terms["reward"]
        n = self.pixels_per_epoch
        kl = self.model.kl().to(nll) / n
        prior = self.model.prior_l2().to(nll) / n
        return {
            "loss": nll + kl + prior + reward,
            "nll": nll,
            "kl": kl,
            "prior_l2": prior,
            "reward": reward,
            "inlier_ratio": (1 - out.p_out).mean().detach(),
        }

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int):
        epoch = self.current_epoch
        terms = self.loss_terms(batch, epoch)
        if not torch.isfinite(terms["loss"]):
            self.bad_steps += 1
            log.warning(
                "non-finite loss at epoch %d, batch %d: batch skipped (%d in a row)", epoch, batch_idx, self.bad_steps
            )
            self.log("train/skipped_nonfinite", float(self.bad_steps))
            if self.bad_steps > self.hparams.max_bad_steps:
                raise RuntimeError(
                    f"the loss was not finite for {self.bad_steps} consecutive steps (epoch {epoch}); "
                    "lower model.lr or check the data for NaN disparities"
                )
            return None  # Lightning skips the optimiser step
        self.bad_steps = 0
        sigma_in, sigma_out = self.sigmas(epoch)
        self.log_dict(
            {f"train/{k}": v.detach() for k, v in terms.items()}, prog_bar=False, batch_size=batch["d_raw"].shape[0]
        )
        self.log("train/loss_step", terms["loss"].detach(), prog_bar=True)
        self.log_dict(
            {
                "schedule/sigma_in": sigma_in,
                "schedule/sigma_out": sigma_out,
                "schedule/reward_factor": self.reward.factor(epoch),
            },
            on_step=False,
            on_epoch=True,
        )
        return terms["loss"]

    def on_validation_epoch_start(self) -> None:
        self._val_rows: dict[int, torch.Tensor] = {}  # per validation record: its sums
        self._val_window = self._matcher_window()

    def _matcher_window(self) -> int:
        """The window of the matcher behind the validation records (the discontinuity margin's
        default is half of it)."""
        matcher = getattr(getattr(self._attached_trainer(), "datamodule", None), "matcher", None)
        if matcher is not None:
            return int(matcher.window)
        selection = self.selection
        reach_unknown = selection.needs_full_search and selection.full_search_reach is None
        if selection.discontinuity_margin is None or reach_unknown:
            raise ValueError(
                "validation without a StereoDataModule does not know the matcher's window: set "
                "model.selection.discontinuity_margin and model.selection.full_search_reach (half the window; 0: none)"
            )
        return 1  # unused: the margin and the reach are explicit

    def _attached_trainer(self):
        try:
            return self.trainer
        except RuntimeError:  # a module run by hand, outside a Trainer
            return None

    def _selection_maps(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor | None]:
        maps = {}
        for key, needed in (
            ("peak_margin", self.selection.needs_peak_margin),
            ("full_search_margin", self.selection.needs_full_search),
        ):
            if needed and key not in batch:
                raise ValueError(
                    f"the validation batches carry no {key!r}, which model.selection's screens read: validate "
                    "with kstereo.data.datamodule.StereoDataModule, or turn that screen off in model.selection"
                )
            maps[key] = batch[key] if needed else None
        return maps

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        # Pixel-weighted over the whole validation set: sums per record here, ratios at epoch end.
        out = self.model.predict(*self._inputs(batch))  # the pipeline's single pass
        screened = self.selection.screen(out.p_out, batch["d_raw"], self._val_window, **self._selection_maps(batch))
        known = batch["valid"].bool() & torch.isfinite(batch["disparity"])
        error = torch.where(known, (out.disparity - batch["disparity"]).abs(), torch.zeros_like(out.disparity))
        raw_error = torch.where(known, (batch["d_raw"] - batch["disparity"]).abs(), torch.zeros_like(out.disparity))
        validated = known & (screened <= self.selection.threshold)
        per_image = torch.stack(
            [
                known.sum((1, 2, 3)),
                validated.sum((1, 2, 3)),
                error.sum((1, 2, 3)),
                (error * validated).sum((1, 2, 3)),
                (raw_error * validated).sum((1, 2, 3)),
                (1 - out.p_out).mean((1, 2, 3)),
                torch.ones_like(out.p_out[:, 0, 0, 0]),  # images, however the loader batches them
            ],
            1,
        ).double()
        indices = batch.get("index")
        for b, row in enumerate(per_image.cpu()):
            # a record the distributed sampler repeats to even out the shards overwrites itself
            key = int(indices[b]) if indices is not None else -1 - len(self._val_rows)
            self._val_rows[key] = row

    def _reduced_validation_sums(self) -> torch.Tensor:
        """The sums over every validation record, each counted once across processes.

        Under DDP each process holds its shard's rows by record index; the padding sampler
        repeats a few records on other processes with the same rows, so the rows are combined
        by their maximum (every sum is >= 0 and a process that did not see a record holds 0)
        and then added up. Records without an index (another loader) are added as they come.
        """
        indexed = {k: v for k, v in self._val_rows.items() if k >= 0}
        loose = sum((v for k, v in self._val_rows.items() if k < 0), torch.zeros(7, dtype=torch.float64))
        trainer = self._attached_trainer()
        distributed = trainer is not None and trainer.world_size > 1
        size = torch.tensor([max(indexed, default=-1) + 1], device=self.device)
        size = int(_all_reduce(size, "max")) if distributed else int(size)
        table = torch.zeros(size, 7, dtype=torch.float64)
        for k, row in indexed.items():
            table[k] = row
        if distributed:
            table = _all_reduce(table.to(self.device), "max").cpu()
            loose = _all_reduce(loose.to(self.device), "sum").cpu()
        return table.sum(0) + loose

    def on_validation_epoch_end(self) -> None:
        known, validated, err_all, err_val, raw_val, inliers, images = self._reduced_validation_sums().tolist()
        metrics = {
            "val/mae_all": err_all / max(known, 1.0),
            # no validated pixel: report the worst case so checkpoint selection never prefers it
            "val/mae_validated": err_val / validated if validated else float("inf"),
            "val/raw_mae_validated": raw_val / validated if validated else float("inf"),
            "val/density": validated / max(known, 1.0),
            "val/inlier_ratio": inliers / max(images, 1.0),
        }
        # already the whole set's figures, equal on every process: their mean over processes is them
        self.log_dict(metrics, prog_bar=False, sync_dist=True)
        self.log("val_mae", metrics["val/mae_validated"], prog_bar=True, sync_dist=True)
        self.log("val_density", metrics["val/density"], prog_bar=True, sync_dist=True)

    def configure_optimizers(self):
        optimizer = torch.optim.AdamW(self.parameters(), lr=self.hparams.lr, weight_decay=self.hparams.weight_decay)
        epochs = max(1, int(self.trainer.max_epochs or 1)) if self.trainer is not None else 1
        scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=epochs, eta_min=self.hparams.lr_min)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "epoch"}}


def _all_reduce(tensor: torch.Tensor, op: str) -> torch.Tensor:
    """``tensor`` reduced over the default process group (``"max"`` or ``"sum"``)."""
    import torch.distributed as dist

    reduce_op = dist.ReduceOp.MAX if op == "max" else dist.ReduceOp.SUM
    dist.all_reduce(tensor, op=reduce_op)
    return tensor
