import csv
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from kstereo.training.run import CONFIG_DIR, build, train

EXPERIMENTS = ["apstereo", "ablation_no_outlier", "quick"]


def compose_cfg(*overrides: str):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose("train", overrides=list(overrides), return_hydra_config=False)


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_compose_every_experiment(experiment, tmp_path):
    cfg = compose_cfg(f"+experiment={experiment}", f"run_dir={tmp_path}")
    assert cfg.model.sigma_in > 0 and cfg.model.e_f > cfg.model.e_t
    if experiment == "ablation_no_outlier":
        assert cfg.model.model.outlier_branch is False and cfg.model.sigma_in == cfg.model.sigma_out == 1.0


QUICK_DATA = [
    "data.train_scenes=4",
    "data.val_scenes=1",
    "data.height=120",
    "data.width=160",
    "data.max_disparity=48",
    "data.levels=3",
    "data.crop=48",
    "data.batch_size=4",
    "data.samples_per_epoch=16",
]


def quick_cfg(tmp_path: Path, *extra: str, experiment: str = "quick"):
    sizes = QUICK_DATA if experiment != "quick" else []
    cfg = compose_cfg(
        f"+experiment={experiment}",
        f"data.cache_dir={tmp_path / 'cache'}",
        "trainer.enable_progress_bar=false",
        *sizes,
        *extra,
    )
    cfg.run_dir = str(tmp_path / "run")
    return cfg


def test_quick_fast_dev_run(tmp_path):
    cfg = quick_cfg(tmp_path, "+trainer.fast_dev_run=true")
    metrics = train(cfg)
    assert "train/loss" in metrics and all(
        torch.isfinite(torch.tensor(v)) for k, v in metrics.items() if k.startswith("train/")
    )


def test_ablation_fast_dev_run(tmp_path):
    cfg = quick_cfg(tmp_path, "+trainer.fast_dev_run=true", experiment="ablation_no_outlier")
    datamodule, module, trainer = build(cfg)
    assert not module.model.has_outlier_branch
    trainer.fit(module, datamodule=datamodule)


@pytest.mark.slow
def test_resume_continues_at_saved_epoch_with_schedule(tmp_path):
    cfg = quick_cfg(tmp_path, "trainer.max_epochs=2", "model.e_t=0", "model.e_f=4", "model.sigma_0=2.0")
    train(cfg)
    ckpt = Path(cfg.run_dir) / "checkpoints" / "last.ckpt"
    assert ckpt.is_file()
    saved = torch.load(ckpt, weights_only=True)
    assert saved["epoch"] == 1
    cfg2 = quick_cfg(
        tmp_path, "trainer.max_epochs=4", "model.e_t=0", "model.e_f=4", "model.sigma_0=2.0", f"ckpt_path={ckpt}"
    )
    cfg2.run_dir = str(tmp_path / "run2")
    datamodule, module, trainer = build(cfg2)
    trainer.fit(module, datamodule=datamodule, ckpt_path=str(ckpt))
    assert trainer.current_epoch == 4
    rows = list(csv.DictReader(open(Path(cfg2.run_dir) / "logs" / "metrics.csv")))
    logged = {int(r["epoch"]): float(r["schedule/sigma_in"]) for r in rows if r.get("schedule/sigma_in")}
    assert set(logged) == {2, 3}  # resumed at epoch 2
    for epoch, value in logged.items():  # the paper's formula, e_t = 0, e_f = 4
        assert abs(value - (2.0 + epoch / 4 * (0.25 - 2.0))) < 1e-6


def test_schedule_values_logged_equal_formula(tmp_path):
    cfg = quick_cfg(
        tmp_path, "trainer.max_epochs=3", "model.e_t=1", "model.e_f=3", "data.samples_per_epoch=4", "model.sigma_0=2.0"
    )
    train(cfg)
    rows = list(csv.DictReader(open(Path(cfg.run_dir) / "logs" / "metrics.csv")))
    logged = {
        int(r["epoch"]): (
            float(r["schedule/sigma_in"]),
            float(r["schedule/sigma_out"]),
            float(r["schedule/reward_factor"]),
        )
        for r in rows
        if r.get("schedule/sigma_in")
    }
    for epoch, (s_in, s_out, factor) in logged.items():
        ramp = 0.0 if epoch <= 1 else (min(3, epoch) - 1) / 2
        assert abs(s_in - (2.0 + ramp * (0.25 - 2.0))) < 1e-6
        assert abs(s_out - (2.0 + ramp * (8.0 - 2.0))) < 1e-6
        assert abs(factor - (1 - ramp)) < 1e-6


def constant_batch(n: int, size: int, d_raw: float, disparity: float) -> dict:
    """A training batch of constant maps: zero costs, full support, every pixel with ground truth."""
    return {
        "d_raw": torch.full((n, 1, size, size), d_raw),
        "cost_volume": torch.zeros(n, 7, size, size),
        "support": torch.ones(n, 7, size, size),
        "disparity": torch.full((n, 1, size, size), disparity),
        "valid": torch.ones(n, 1, size, size, dtype=torch.bool),
    }


def test_loss_finite_on_constant_images_and_all_outliers(tmp_path):
    from kstereo.training import RefinerModule

    module = RefinerModule(model={"radius": 3})
    b = constant_batch(2, 24, d_raw=10.0, disparity=60.0)
    for epoch in (0, 5, 50):
        terms = module.loss_terms(b, epoch)
        assert all(torch.isfinite(v) for v in terms.values())
    b["valid"][:] = False
    assert torch.isfinite(module.loss_terms(b, 0)["loss"])


def run_cli(*args: str, cwd: Path):
    return subprocess.run(
        [sys.executable, "-m", "kstereo.train", *args], capture_output=True, text=True, cwd=cwd, timeout=300
    )


def test_cli_bad_input_is_one_line(tmp_path):
    bad_root = run_cli(
        "+experiment=quick", f"data.root={tmp_path / 'nowhere'}", f"hydra.run.dir={tmp_path / 'r'}", cwd=tmp_path
    )
    assert bad_root.returncode == 2 and "folder not found" in bad_root.stderr and "Traceback" not in bad_root.stderr
    bad_group = run_cli("model=nope", f"hydra.run.dir={tmp_path / 'r'}", cwd=tmp_path)
    # Hydra reports composition errors itself: the cause and the options that exist, no frames
    assert bad_group.returncode != 0 and "Traceback" not in bad_group.stderr
    assert "Could not find 'model/nope'" in bad_group.stderr and "Available options in 'model'" in bad_group.stderr


def test_cli_checkpoint_from_other_architecture(tmp_path):
    cfg = quick_cfg(tmp_path, "+trainer.fast_dev_run=true")
    datamodule, module, trainer = build(cfg)
    other = {"state_dict": {"model.stem.0.weight": torch.zeros(3, 3, 1, 1)}, "epoch": 0}
    path = tmp_path / "other.ckpt"
    torch.save(other, path)
    out = run_cli(
        "+experiment=quick",
        f"data.cache_dir={tmp_path / 'cache'}",
        f"ckpt_path={path}",
        f"hydra.run.dir={tmp_path / 'r'}",
        cwd=tmp_path,
    )
    assert out.returncode == 2 and "another architecture" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.slow
def test_sigkill_mid_training_resumes_to_same_step_count(tmp_path):
    """A run killed hard resumes from last.ckpt and ends with the uninterrupted step count."""
    import os
    import signal
    import time

    run = tmp_path / "run"
    args = [
        "+experiment=quick",
        f"data.cache_dir={tmp_path / 'cache'}",
        "trainer.max_epochs=8",
        "data.samples_per_epoch=32",
        "trainer.enable_progress_bar=false",
        f"hydra.run.dir={run}",
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "kstereo.train", *args],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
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
    out = run_cli(*args, f"ckpt_path={last}", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    final = torch.load(last, weights_only=True)
    assert final["epoch"] == 7 and final["global_step"] == 8 * (32 // 4)


def test_nonfinite_loss_is_skipped_then_stops(tmp_path):
    from kstereo.training import RefinerModule

    module = RefinerModule(model={"radius": 3}, max_bad_steps=2)
    batch = constant_batch(1, 16, d_raw=5.0, disparity=5.0)
    with torch.no_grad():
        module.model.regression[-1].weight_mu.fill_(float("nan"))
    module.log = lambda *a, **k: None  # no trainer attached
    module.log_dict = lambda *a, **k: None
    assert module.training_step(batch, 0) is None and module.training_step(batch, 1) is None
    with pytest.raises(RuntimeError, match="not finite for 3 consecutive steps"):
        module.training_step(batch, 2)


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ("model.e_f=2", r"e_f \(end of the transition\) must be greater than e_t"),
        ("model.sigma_in=0", "sigma_0 must be > 0|sigma_f must be > 0|sigma_in must be > 0"),
        ("model.threshold=1.5", r"threshold must be in \[0, 1\]"),
        ("model.lr=fast", "lr must be a number"),
    ],
)
def test_impossible_settings_rejected_before_any_work(tmp_path, override, match):
    import re

    out = run_cli(
        "+experiment=quick",
        f"data.cache_dir={tmp_path / 'cache'}",
        override,
        "model.e_t=3",
        f"hydra.run.dir={tmp_path / 'r'}",
        cwd=tmp_path,
    )
    assert out.returncode == 2 and re.search(match, out.stderr), out.stderr[-1500:]
    assert "Traceback" not in out.stderr and not (tmp_path / "cache").exists()  # nothing rendered


@pytest.mark.slow
def test_ddp_two_cpu_processes_gloo(tmp_path):
    """trainer=ddp: Lightning's own strategy, two CPU processes with the gloo backend."""
    out = run_cli(
        "+experiment=quick",
        "trainer=ddp",
        "trainer.accelerator=cpu",
        "trainer.devices=2",
        "trainer.max_epochs=1",
        "trainer.enable_progress_bar=false",
        f"data.cache_dir={tmp_path / 'cache'}",
        f"hydra.run.dir={tmp_path / 'run'}",
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "distributed_backend=gloo" in out.stderr + out.stdout
    assert torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] > 0


def test_validation_inlier_ratio_counts_images_not_batches():
    from kstereo.training import RefinerModule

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
