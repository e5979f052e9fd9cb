"""kstereo.training.run and ``python -m kstereo.train``: fitting, resuming, the CLI's output and errors."""

import csv
import io
import re
import sys
from pathlib import Path

import pytest
import torch

from kstereo.training.callbacks import CURVES_FILE, LOG_FILE, EpochReport
from kstereo.training.checkpoint import CheckpointError
from kstereo.training.quiet import quiet_lightning
from kstereo.training.run import _one_line, build, draws_progress_bar, train

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def metrics_rows(run_dir) -> list[dict]:
    with open(Path(run_dir) / "logs" / "metrics.csv") as f:
        return list(csv.DictReader(f))


def test_quick_fast_dev_run(quick_cfg):
    metrics = train(quick_cfg("+trainer.fast_dev_run=true"))
    assert "train/loss" in metrics and all(
        torch.isfinite(torch.tensor(v)) for k, v in metrics.items() if k.startswith("train/")
    )


def test_ablation_fast_dev_run(quick_cfg):
    datamodule, module, trainer = build(quick_cfg("+trainer.fast_dev_run=true", experiment="ablation_no_outlier"))
    assert not module.model.has_outlier_branch
    with quiet_lightning():
        trainer.fit(module, datamodule=datamodule)


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _report(trainer) -> EpochReport:
    (report,) = [c for c in trainer.callbacks if isinstance(c, EpochReport)]
    return report


def test_progress_bar_on_a_terminal_epoch_lines_elsewhere(compose_cfg, tmp_path, monkeypatch):
    from lightning.pytorch.callbacks import RichProgressBar

    cfg = compose_cfg("+experiment=quick", f"data.cache_dir={tmp_path}", f"run_dir={tmp_path / 'run'}")
    monkeypatch.setattr(sys, "stdout", Terminal())
    monkeypatch.setattr(sys, "stderr", Terminal())
    trainer = build(cfg)[2]
    assert draws_progress_bar(cfg) and isinstance(trainer.progress_bar_callback, RichProgressBar)
    assert _report(trainer).echo is False
    monkeypatch.setattr(sys, "stderr", io.StringIO())  # nohup, a cluster job, CI
    trainer = build(cfg)[2]
    assert not draws_progress_bar(cfg) and trainer.progress_bar_callback is None and _report(trainer).echo
    monkeypatch.setattr(sys, "stderr", Terminal())
    cfg.trainer.enable_progress_bar = False
    assert not draws_progress_bar(cfg) and _report(build(cfg)[2]).echo


def test_schedule_logged_equals_formula_and_pixels_per_epoch_saved(quick_cfg):
    cfg = quick_cfg(
        "trainer.max_epochs=3", "model.e_t=1", "model.e_f=3", "data.samples_per_epoch=4", "model.sigma_0=2.0"
    )
    train(cfg)
    logged = {
        int(r["epoch"]): (
            float(r["schedule/sigma_in"]),
            float(r["schedule/sigma_out"]),
            float(r["schedule/reward_factor"]),
        )
        for r in metrics_rows(cfg.run_dir)
        if r.get("schedule/sigma_in")
    }
    assert set(logged) == {0, 1, 2}
    for epoch, (s_in, s_out, factor) in logged.items():
        ramp = 0.0 if epoch <= 1 else (min(3, epoch) - 1) / 2
        assert abs(s_in - (2.0 + ramp * (0.25 - 2.0))) < 1e-6
        assert abs(s_out - (2.0 + ramp * (8.0 - 2.0))) < 1e-6
        assert abs(factor - (1 - ramp)) < 1e-6
    expected = 4 * cfg.data.crop**2  # samples_per_epoch * crop ** 2
    assert f"pixels_per_epoch: {float(expected)}" in (Path(cfg.run_dir) / "logs" / "hparams.yaml").read_text()
    ckpt = torch.load(Path(cfg.run_dir) / "checkpoints" / "last.ckpt", weights_only=True)
    assert ckpt["hyper_parameters"]["pixels_per_epoch"] == expected


@pytest.mark.slow
def test_resume_continues_at_saved_epoch_with_schedule_and_history(tmp_path, quick_cfg, make_quick_cfg):
    schedule = ("model.e_t=0", "model.e_f=4", "model.sigma_0=2.0")
    cfg = quick_cfg("trainer.max_epochs=2", *schedule)
    train(cfg)
    ckpt = Path(cfg.run_dir) / "checkpoints" / "last.ckpt"
    assert torch.load(ckpt, weights_only=True)["epoch"] == 1
    cfg2 = make_quick_cfg(tmp_path / "run2", "trainer.max_epochs=4", *schedule, f"ckpt_path={ckpt}")
    train(cfg2)
    saved = torch.load(Path(cfg2.run_dir) / "checkpoints" / "last.ckpt", weights_only=True)
    assert saved["epoch"] == 3
    logged = {
        int(r["epoch"]): float(r["schedule/sigma_in"]) for r in metrics_rows(cfg2.run_dir) if r.get("schedule/sigma_in")
    }
    assert set(logged) == {2, 3}  # resumed at epoch 2
    for epoch, value in logged.items():  # the paper's formula, e_t = 0, e_f = 4
        assert abs(value - (2.0 + epoch / 4 * (0.25 - 2.0))) < 1e-6
    # the learning curves of the resumed run cover the epochs before the resume too
    history = saved["callbacks"]["EpochReport"]["history"]
    assert [row["epoch"] for row in history] == [0.0, 1.0, 2.0, 3.0]
    assert (Path(cfg2.run_dir) / CURVES_FILE).is_file()


@pytest.mark.slow
def test_cli_quick_run_reports_itself_off_a_terminal(tmp_path, quick_cache, run_cli):
    run = tmp_path / "run"
    out = run_cli("+experiment=quick", f"data.cache_dir={quick_cache}", f"hydra.run.dir={run}", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    epoch_line = re.compile(r"\[kstereo\.train\.epochs\]\[INFO\] - epoch (\d)/1: train loss .* s$", re.M)
    run_log = (run / LOG_FILE).read_text()
    assert epoch_line.findall(out.stderr) == epoch_line.findall(run_log) == ["0", "1"]  # once each
    assert "refiner parameters" in run_log  # Hydra's own lines share the file
    assert not epoch_line.search(out.stdout) and "Epoch 1/1" not in out.stdout  # neither copied nor a bar frame
    assert (run / CURVES_FILE).read_bytes()[:8] == PNG_MAGIC
    output = out.stdout + out.stderr
    for noise in ("Tip:", "litlogger", "litmodels", "deprecated", "Traceback", "FLOPs"):
        assert noise not in output, noise
    # it ends by naming what it wrote and the command that uses the exported weights
    block = out.stdout[out.stdout.rindex("kstereo.train: wrote ") :].splitlines()
    assert block[0] == f"kstereo.train: wrote {run.resolve()}"
    named = {line.split("  ")[1].strip(): line.rsplit("  ", 1)[1] for line in block[1 : block.index("next:")]}
    assert {"best checkpoint", "last checkpoint", "refiner weights", "best validation", "last validation"} <= set(named)
    for label in ("best checkpoint", "last checkpoint", "refiner weights"):
        assert (run / named[label]).is_file(), label
    weights = (run / named["refiner weights"]).resolve()
    assert named["refiner weights"] == "refiner.pt" and "MAE" in named["best validation"]
    assert block[block.index("next:") + 1].split() == [
        "python", "-m", "kstereo.refine", "LEFT", "RIGHT", "--max-disparity", "48",
        "--checkpoint", str(weights), "--output", "result",
    ]  # fmt: skip
    from kstereo.inference import StereoPipeline

    pipe = StereoPipeline.from_checkpoint(weights, 48)  # what --checkpoint loads
    assert (pipe.matcher.window, pipe.matcher.levels) == (7, 3)


def test_cli_bad_input_is_one_line(tmp_path, run_cli):
    out = run_cli(
        "+experiment=quick", f"data.root={tmp_path / 'nowhere'}", f"hydra.run.dir={tmp_path / 'r'}", cwd=tmp_path
    )
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert (
        out.stderr.strip().splitlines()[-1].startswith("kstereo.train: data.root=") and "folder not found" in out.stderr
    )


@pytest.mark.slow
def test_cli_unknown_config_option_lists_the_options(tmp_path, run_cli):
    out = run_cli("model=nope", f"hydra.run.dir={tmp_path / 'r'}", cwd=tmp_path)
    # Hydra reports composition errors itself: the cause and the options that exist, no frames
    assert out.returncode != 0 and "Traceback" not in out.stderr
    assert "Could not find 'model/nope'" in out.stderr and "Available options in 'model'" in out.stderr


def test_checkpoint_from_other_architecture_refused_before_any_work(tmp_path, compose_cfg):
    path = tmp_path / "other.ckpt"
    torch.save({"state_dict": {"model.stem.0.weight": torch.zeros(3, 3, 1, 1)}, "epoch": 0}, path)
    cfg = compose_cfg("+experiment=quick", f"data.cache_dir={tmp_path / 'cache'}", f"run_dir={tmp_path / 'run'}")
    cfg.ckpt_path = str(path)
    with pytest.raises(CheckpointError) as info:
        train(cfg)
    assert "another architecture" in _one_line(info.value)
    assert not (tmp_path / "cache").exists()  # nothing rendered


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ("model.e_f=2", r"e_f \(end of the transition\) must be greater than e_t"),
        ("model.sigma_in=0", "sigma_0 must be > 0|sigma_f must be > 0|sigma_in must be > 0"),
        ("model.threshold=1.5", r"threshold must be in \[0, 1\]"),
        ("model.lr=fast", "lr must be a number"),
        ("model.pixels_per_epoch=-1", "pixels_per_epoch must be > 0"),
        ("data.crop=8", "data.crop must be at least 16 px"),
        ("data.modalities=[nir,ir]", r"data.modalities must list each of \('nir', 'rgb'\) at most once"),
    ],
)
def test_impossible_settings_rejected_in_one_line_before_any_work(tmp_path, compose_cfg, override, match):
    cache = tmp_path / "cache"
    cfg = compose_cfg("+experiment=quick", f"data.cache_dir={cache}", override, "model.e_t=3", f"run_dir={tmp_path}")
    with pytest.raises(Exception) as info:
        train(cfg)
    message = _one_line(info.value)
    assert message is not None and re.search(match, message) and "\n" not in message, message
    assert not cache.exists()  # nothing rendered


def test_a_mandatory_setting_left_unset_is_named_before_any_work(tmp_path, compose_cfg):
    cache = tmp_path / "cache"
    cfg = compose_cfg("+experiment=quick", f"data.cache_dir={cache}", "data.val_scenes=???", f"run_dir={tmp_path}")
    with pytest.raises(ValueError) as info:
        train(cfg)  # Hydra's instantiate would drop it and take the code's default
    assert (
        _one_line(info.value)
        == "set data.val_scenes on the command line (e.g. data.val_scenes=...): the config leaves it ???"
    )
    assert not cache.exists()


def test_a_missing_photo_folder_is_named_before_any_work(tmp_path, compose_cfg):
    cache = tmp_path / "cache"
    overrides = ("+experiment=robust_photos", f"data.photo_dir={tmp_path / 'nowhere'}", f"data.cache_dir={cache}")
    with pytest.raises(Exception) as info:
        train(compose_cfg(*overrides, f"run_dir={tmp_path}"))
    assert re.search(r"data.photo_dir=.*nowhere: photo folder .*not found", _one_line(info.value))
    assert not cache.exists()


def test_bad_weight_averaging_start_rejected_in_one_line_before_any_work(tmp_path, compose_cfg):
    cache = tmp_path / "cache"
    cfg = compose_cfg("+experiment=quick", f"data.cache_dir={cache}", "average_weights_from=-1", f"run_dir={tmp_path}")
    with pytest.raises(ValueError) as info:
        train(cfg)
    assert _one_line(info.value) == "average_weights_from=-1 must be an epoch index >= 0 (or null: off)"
    assert not cache.exists()


@pytest.mark.slow
def test_sigkill_mid_training_resumes_to_same_step_count(tmp_path, quick_cache):
    """A run killed hard resumes from last.ckpt and ends with the uninterrupted step count."""
    import os
    import signal
    import subprocess
    import time

    run = tmp_path / "run"
    args = [
        "+experiment=quick",
        f"data.cache_dir={quick_cache}",
        "trainer.max_epochs=8",
        "data.samples_per_epoch=32",
        "trainer.enable_progress_bar=false",
        f"hydra.run.dir={run}",
    ]
    command = [sys.executable, "-m", "kstereo.train", *args]
    proc = subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    last = run / "checkpoints" / "last.ckpt"
    deadline = time.time() + 240
    while time.time() < deadline:
        if last.is_file() and torch.load(last, weights_only=True)["epoch"] >= 2:
            break
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = torch.load(last, weights_only=True)  # the previous checkpoint is intact
    assert 2 <= killed_at["epoch"] < 7
    out = subprocess.run([*command, f"ckpt_path={last}"], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    final = torch.load(last, weights_only=True)
    assert final["epoch"] == 7 and final["global_step"] == 8 * (32 // 4)


@pytest.mark.slow
def test_ddp_two_cpu_processes_gloo(tmp_path, quick_cache, run_cli):
    """trainer=ddp: Lightning's own strategy, two CPU processes with the gloo backend."""
    out = run_cli(
        "+experiment=quick",
        "trainer=ddp",
        "trainer.accelerator=cpu",
        "trainer.devices=2",
        "trainer.max_epochs=1",
        f"data.cache_dir={quick_cache}",
        f"hydra.run.dir={tmp_path / 'run'}",
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "distributed_backend=gloo" in out.stderr + out.stdout
    assert torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] > 0
    # one process writes the epoch lines
    assert len(re.findall(r"epoch 0/0: train loss", (tmp_path / "run" / LOG_FILE).read_text())) == 1
