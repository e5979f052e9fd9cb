"""kstereo.training.callbacks: the per-epoch line in run.log and on stderr, the learning curves, the
weight averaging of the run's tail."""

import contextlib
import io
import logging
import re
from pathlib import Path
from types import SimpleNamespace

import lightning as L
import pytest
import torch

from kstereo.training.callbacks import CURVES_FILE, LOG_FILE, EpochReport, TailWeightAveraging
from kstereo.training.run import train

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
EPOCH_LINE = re.compile(
    r"epoch (\d+)/(\d+): train loss (-?\d+\.\d{4}), val MAE (\d+\.\d{4}|inf) px, density (\d+\.\d)%, "
    r"sigma_in/out (\d+\.\d{3})/(\d+\.\d{3}) px, (\d+\.\d) s"
)


def fake_trainer(**metrics):
    return SimpleNamespace(
        is_global_zero=True,
        sanity_checking=False,
        current_epoch=0,
        max_epochs=3,
        callback_metrics={k: torch.tensor(v) for k, v in metrics.items()},
    )


def one_epoch(report, trainer, losses=(1.0, 3.0)):
    report.on_train_epoch_start(trainer, None)
    for loss in losses:
        report.on_train_batch_end(trainer, None, {"loss": torch.tensor(loss)}, None, 0)
    report.on_train_batch_end(trainer, None, None, None, 0)  # a skipped batch
    report.on_validation_end(trainer, None)
    report.on_train_epoch_end(trainer, None)


METRICS = {"schedule/sigma_in": 0.5, "schedule/sigma_out": 4.0, "val/mae_validated": 0.25, "val/density": 0.4}


def test_epoch_line_values_in_run_log_and_on_stderr(tmp_path):
    report, trainer, err = EpochReport(tmp_path, echo=True), fake_trainer(**METRICS), io.StringIO()
    with contextlib.redirect_stderr(err):
        report.on_fit_start(trainer, None)
        one_epoch(report, trainer)
    report.teardown(trainer, None, "fit")
    text = (tmp_path / LOG_FILE).read_text()
    assert "epoch 0/2: train loss 2.0000, val MAE 0.2500 px, density 40.0%, sigma_in/out 0.500/4.000 px" in text
    assert EPOCH_LINE.search(err.getvalue()) and "kstereo.train.epochs" in text
    logger = logging.getLogger("kstereo.train.epochs")
    assert logger.handlers == [] and logger.propagate  # closed: nothing left attached


def test_no_stderr_when_echo_off_and_nothing_off_rank_zero(tmp_path):
    err, trainer = io.StringIO(), fake_trainer(**METRICS)
    with contextlib.redirect_stderr(err):
        quiet = EpochReport(tmp_path / "a", echo=False)
        quiet.on_fit_start(trainer, None)
        one_epoch(quiet, trainer)
        quiet.teardown(trainer, None, "fit")
        other_rank = EpochReport(tmp_path / "b", echo=True)
        trainer.is_global_zero = False
        other_rank.on_fit_start(trainer, None)
        one_epoch(other_rank, trainer)
        other_rank.on_fit_end(trainer, None)
    assert err.getvalue() == "" and EPOCH_LINE.search((tmp_path / "a" / LOG_FILE).read_text())
    assert not (tmp_path / "b").exists() and len(other_rank.history) == 1


def test_validation_values_never_stale(tmp_path):
    report, trainer = EpochReport(tmp_path, echo=False), fake_trainer(**METRICS)
    report.on_fit_start(trainer, None)
    one_epoch(report, trainer)
    trainer.current_epoch = 1
    report.on_train_epoch_start(trainer, None)  # an epoch without validation
    report.on_train_epoch_end(trainer, None)
    report.teardown(trainer, None, "fit")
    assert "epoch 1/2: train loss n/a, val MAE n/a, density n/a" in (tmp_path / LOG_FILE).read_text()


def test_interrupted_run_still_plots_and_history_resumes(tmp_path):
    report, trainer = EpochReport(tmp_path, echo=False), fake_trainer(**METRICS)
    report.on_fit_start(trainer, None)
    one_epoch(report, trainer)
    report.on_exception(trainer, None, KeyboardInterrupt())
    assert (tmp_path / CURVES_FILE).read_bytes()[:8] == PNG_MAGIC
    assert "training interrupted in epoch 0 (KeyboardInterrupt)" in (tmp_path / LOG_FILE).read_text()
    resumed = EpochReport(tmp_path / "resumed")
    resumed.load_state_dict(report.state_dict())
    assert resumed.history == report.history and resumed.history[0]["train_loss"] == 2.0


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory, make_quick_cfg):
    """One ``+experiment=quick`` fit in this process, its stderr captured."""
    run_dir = tmp_path_factory.mktemp("quick") / "run"
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        train(make_quick_cfg(run_dir))
    return run_dir, err.getvalue()


@pytest.mark.slow  # a training run
def test_quick_run_reports_every_epoch_in_run_log_and_stderr(quick_run):
    run_dir, stderr = quick_run
    for text in ((run_dir / LOG_FILE).read_text(), stderr):
        epochs = [match.group(1, 2) for match in EPOCH_LINE.finditer(text)]
        assert epochs == [("0", "1"), ("1", "1")]  # quick: two epochs
    assert "fit done: 2 epochs" in stderr


def test_quick_run_writes_learning_curves_and_saves_history(quick_run):
    run_dir, _ = quick_run
    assert (run_dir / CURVES_FILE).read_bytes()[:8] == PNG_MAGIC
    state = torch.load(Path(run_dir) / "checkpoints" / "last.ckpt", weights_only=True)["callbacks"]["EpochReport"]
    assert [row["epoch"] for row in state["history"]] == [0.0, 1.0]
    assert state["history"][1]["sigma_in"] == 0.25  # quick: e_f = 1, the final sigma_in in epoch 1


class _Line(L.LightningModule):
    """y = w x on a fixed batch, plain SGD: each step's weights are known exactly."""

    def __init__(self) -> None:
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))
        self.steps: list[float] = []  # live weights after each optimiser step
        self.validated: list[float] = []  # the weights each validation saw

    def training_step(self, batch, batch_idx):
        x, y = batch
        return ((self.w * x - y) ** 2).mean()

    def on_train_batch_end(self, outputs, batch, batch_idx) -> None:
        self.steps.append(float(self.w.detach()))

    def validation_step(self, batch, batch_idx) -> None:
        self.validated.append(float(self.w.detach()))

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


def _line_loader():
    data = torch.utils.data.TensorDataset(torch.ones(3, 1), torch.full((3, 1), 2.0))
    return torch.utils.data.DataLoader(data, batch_size=1)


def _fit_line(tmp_path, start_epoch, max_epochs, ckpt_path=None):
    from lightning.pytorch.callbacks import ModelCheckpoint

    model = _Line()
    trainer = L.Trainer(
        max_epochs=max_epochs,
        callbacks=[
            TailWeightAveraging(start_epoch),
            ModelCheckpoint(dirpath=tmp_path, filename="last", save_top_k=1, enable_version_counter=False),
        ],
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
    )
    trainer.fit(model, _line_loader(), _line_loader(), ckpt_path=ckpt_path)
    return model


def test_weight_averaging_is_the_mean_of_the_tail_steps(tmp_path):
    model = _fit_line(tmp_path, start_epoch=1, max_epochs=3)
    live, tail = model.steps, model.steps[3:]  # 3 steps an epoch; epochs 1 and 2 averaged
    assert float(model.w.detach()) == pytest.approx(sum(tail) / len(tail))  # fitting ends on the average
    # epoch 0 validated the live weights (not the untrained copy), epoch 1 the average of its steps
    assert model.validated[0] == pytest.approx(live[2]) and model.validated[1] != 0.0
    assert model.validated[3] == pytest.approx(sum(live[3:6]) / 3)
    saved = torch.load(tmp_path / "last.ckpt", weights_only=True)
    assert float(saved["state_dict"]["w"]) == pytest.approx(sum(tail) / len(tail))
    assert float(saved["current_model_state"]["w"]) == pytest.approx(live[-1])
    assert int(saved["averaging_state"]["n_averaged"]) == 6


def test_weight_averaging_resumes_with_its_average(tmp_path):
    first = _fit_line(tmp_path / "a", start_epoch=1, max_epochs=2)
    resumed = _fit_line(tmp_path / "b", start_epoch=1, max_epochs=3, ckpt_path=tmp_path / "a" / "last.ckpt")
    tail = first.steps[3:] + resumed.steps  # the resumed run continues from the live weights
    assert resumed.steps[0] != pytest.approx(first.steps[-1])  # it trained on
    assert float(resumed.w.detach()) == pytest.approx(sum(tail) / len(tail))


def test_weight_averaging_resumed_before_its_start_averages_what_follows(tmp_path, recwarn):
    first = _fit_line(tmp_path / "a", start_epoch=2, max_epochs=1)
    resumed = _fit_line(tmp_path / "b", start_epoch=2, max_epochs=4, ckpt_path=tmp_path / "a" / "last.ckpt")
    assert float(resumed.w.detach()) == pytest.approx(sum(resumed.steps[3:]) / 6)  # epochs 2 and 3
    assert resumed.validated[0] == pytest.approx(resumed.steps[2]) and len(first.steps) == 3
    assert not [w for w in recwarn if "WeightAveraging" in str(w.message)]


def test_weight_averaging_before_its_start_leaves_the_weights(tmp_path):
    model = _fit_line(tmp_path, start_epoch=5, max_epochs=2)
    assert float(model.w.detach()) == pytest.approx(model.steps[-1])
    assert model.validated[-1] == pytest.approx(model.steps[-1])
    assert "current_model_state" not in torch.load(tmp_path / "last.ckpt", weights_only=True)


@pytest.mark.parametrize("start", [-1, 1.5, True, "20"])
def test_weight_averaging_start_must_be_an_epoch(start):
    with pytest.raises(ValueError, match="average_weights_from=.* must be an epoch index >= 0"):
        TailWeightAveraging(start)
