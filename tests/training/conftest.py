"""Fixtures of the training tests: composed configs, quick runs, the CLI, constant batches."""

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from kstereo.training.run import CONFIG_DIR

# every experiment there is: a new one is covered without editing the tests
# (the training experiments: ``adapt`` belongs to conf/adapt.yaml, python -m kstereo.adapt's config)
EXPERIMENTS = sorted(
    p.stem for p in (Path(CONFIG_DIR) / "experiment").glob("*.yaml") if "adapt" not in OmegaConf.load(p)
)

# the quick experiment's data, to run the other experiments' recipes in seconds
QUICK_DATA = [f"data.{k}={v}" for k, v in OmegaConf.load(Path(CONFIG_DIR) / "experiment" / "quick.yaml").data.items()]


def pytest_generate_tests(metafunc):
    if "experiment" in metafunc.fixturenames:
        metafunc.parametrize("experiment", EXPERIMENTS)


def _compose(*overrides: str):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose("train", overrides=list(overrides), return_hydra_config=False)


@pytest.fixture
def compose_cfg():
    """``compose_cfg(*overrides)``: the main config composed with Hydra's compose API."""
    return _compose


@pytest.fixture(scope="session")
def quick_cache(tmp_path_factory) -> Path:
    """One data cache for the session: the quick scenes are rendered and matched once."""
    return tmp_path_factory.mktemp("quick_cache")


@pytest.fixture(scope="session")
def make_quick_cfg(quick_cache):
    """``make_quick_cfg(run_dir, *overrides, experiment="quick")``: a seconds-long run into ``run_dir``.

    The other experiments get the quick data sizes; all share the session's data cache.
    """

    def make(run_dir: Path, *extra: str, experiment: str = "quick"):
        sizes = QUICK_DATA if experiment != "quick" else []
        cfg = _compose(
            f"+experiment={experiment}",
            f"data.cache_dir={quick_cache}",
            "trainer.enable_progress_bar=false",
            *sizes,
            *extra,
        )
        cfg.run_dir = str(run_dir)
        return cfg

    return make


@pytest.fixture
def quick_cfg(tmp_path, make_quick_cfg):
    """``quick_cfg(*overrides, experiment="quick")``: :func:`make_quick_cfg` into ``tmp_path / "run"``."""

    def make(*extra: str, experiment: str = "quick"):
        return make_quick_cfg(tmp_path / "run", *extra, experiment=experiment)

    return make


@pytest.fixture
def run_cli():
    """``run_cli(*args, cwd=...)``: ``python -m kstereo.train`` in a subprocess, output captured."""

    def run(*args: str, cwd: Path, timeout: float = 300):
        return subprocess.run(
            [sys.executable, "-m", "kstereo.train", *args], capture_output=True, text=True, cwd=cwd, timeout=timeout
        )

    return run


@pytest.fixture
def constant_batch():
    """``constant_batch(n, size, d_raw, disparity)``: constant maps, zero costs, full support and ground truth."""

    def make(n: int, size: int, d_raw: float, disparity: float) -> dict:
        return {
            "d_raw": torch.full((n, 1, size, size), d_raw),
            "cost_volume": torch.zeros(n, 7, size, size),
            "support": torch.ones(n, 7, size, size),
            "disparity": torch.full((n, 1, size, size), disparity),
            "valid": torch.ones(n, 1, size, size, dtype=torch.bool),
        }

    return make
