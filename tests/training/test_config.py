"""kstereo/conf: every experiment composes and instantiates; experiments hold only what differs."""

from pathlib import Path

import pytest
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from kstereo.training.run import CONFIG_DIR, build

CONF = Path(CONFIG_DIR)


def _own_photos(folder: Path) -> str:
    """A folder holding one photograph, for the experiments that texture with the user's own."""
    import numpy as np

    from kstereo.data.io import write_image

    folder.mkdir()
    write_image(folder / "photo.png", np.random.default_rng(0).random((32, 32, 3)).astype(np.float32), 8)
    return str(folder)


def test_every_experiment_instantiates_without_rendering(experiment, compose_cfg, tmp_path):
    cache = tmp_path / "cache"
    overrides = [f"+experiment={experiment}", f"data.cache_dir={cache}", f"run_dir={tmp_path / 'run'}"]
    if compose_cfg(f"+experiment={experiment}").data.photo_dir:  # its folder is the user's: give it one
        overrides.append(f"data.photo_dir={_own_photos(tmp_path / 'photos')}")
    cfg = compose_cfg(*overrides)
    datamodule, module, trainer = build(cfg)
    assert datamodule.crop == cfg.data.crop and datamodule.batch_size == cfg.data.batch_size
    assert module.model.has_outlier_branch == cfg.model.model.outlier_branch
    assert module.hparams.sigma_in == cfg.model.sigma_in and module.hparams.e_f == cfg.model.e_f
    assert trainer.max_epochs == cfg.trainer.max_epochs
    # rendering and matching wait for prepare_data / setup
    assert not cache.exists() and datamodule.train_crops is None


def _leaves(node: dict, prefix: str = ""):
    for key, value in node.items():
        if isinstance(value, dict):
            yield from _leaves(value, f"{prefix}{key}.")
        elif prefix or key != "defaults":
            yield f"{prefix}{key}", value


def test_experiment_overrides_only_what_differs(experiment, compose_cfg, tmp_path):
    own = OmegaConf.to_container(OmegaConf.load(CONF / "experiment" / f"{experiment}.yaml"))
    parents = [entry for entry in own.get("defaults", []) if entry != "_self_"]
    assert len(parents) <= 1, "several parent experiments: compose them here too"
    base = compose_cfg(*(f"+experiment={parent}" for parent in parents), f"run_dir={tmp_path}")
    repeated = [path for path, value in _leaves(own) if OmegaConf.select(base, path) == value]
    assert not repeated, f"experiment/{experiment}.yaml repeats what it inherits: {repeated}"


def test_main_config_holds_no_experiment_and_plus_appends(compose_cfg, tmp_path):
    defaults = OmegaConf.to_container(OmegaConf.load(CONF / "train.yaml").defaults)
    groups = [entry if isinstance(entry, str) else next(iter(entry)) for entry in defaults]
    assert "experiment" not in groups
    assert compose_cfg("+experiment=apstereo", f"run_dir={tmp_path}").trainer.max_epochs == 30
    with pytest.raises(ConfigCompositionException, match=r"\+experiment=apstereo"):
        compose_cfg("experiment=apstereo", f"run_dir={tmp_path}")


def test_no_eval_resolver_and_derived_values_left_to_code(compose_cfg, tmp_path):
    import kstereo.training.run  # noqa: F401 - it once registered a Python-eval resolver on import

    assert not OmegaConf.has_resolver("eval")
    assert not [p.name for p in CONF.rglob("*.yaml") if "${eval:" in p.read_text()]
    assert compose_cfg("+experiment=apstereo", f"run_dir={tmp_path}").model.pixels_per_epoch is None


def test_ablation_is_sigma_one_everywhere_without_outlier_branch(compose_cfg, tmp_path):
    from hydra.utils import instantiate

    cfg = compose_cfg("+experiment=ablation_no_outlier", f"run_dir={tmp_path}")
    module = instantiate(cfg.model, _convert_="all")
    assert not module.model.has_outlier_branch
    assert cfg.trainer.max_epochs == 30  # the apstereo recipe underneath
    assert all(module.sigmas(epoch) == (1.0, 1.0) for epoch in range(cfg.trainer.max_epochs))


def test_refiner_config_names_only_existing_settings():
    import inspect

    from kstereo.models import BayesianRefiner
    from kstereo.training import RefinerModule

    cfg = OmegaConf.load(CONF / "model" / "refiner.yaml")
    module_args = set(inspect.signature(RefinerModule).parameters)
    assert set(cfg) - {"_target_"} <= module_args
    assert set(cfg.model) <= set(inspect.signature(BayesianRefiner).parameters)
    assert "model.model.*" in (CONF / "model" / "refiner.yaml").read_text()  # the header's name for the widths
