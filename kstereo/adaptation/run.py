"""One adaptation run: prepare the pairs, fit (or resume), write ``refiner.pt`` and ``report.md``."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from kstereo.adaptation.data import AdaptationData, PairSpec
from kstereo.adaptation.module import AdaptationModule, AdaptationReport, plot_adaptation_curves
from kstereo.adaptation.report import pooled, self_supervised_figures, write_report

__all__ = ["CONFIG_DIR", "OUTPUTS", "adapt", "compose_config"]

CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")
#: what a run writes in its folder
OUTPUTS = ("refiner.pt", "report.md", "learning_curves.png", "summary.json")


def compose_config(overrides: Sequence[str] = ()) -> DictConfig:
    """The adaptation config (``conf/adapt.yaml`` + ``experiment/adapt.yaml``) with Hydra ``overrides``.

    Example:
        >>> cfg = compose_config(["trainer.max_epochs=2"])
        >>> cfg.trainer.max_epochs, list(cfg.adapt.train)
        (2, ['regression'])
    """
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose("adapt", overrides=list(overrides))


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def adapt(
    cfg: DictConfig, pairs: Sequence[PairSpec], output: str | Path, command: str = "", fresh: bool = False
) -> dict:
    """Adapt the refiner of ``cfg.adapt.checkpoint`` (the shipped one if null) to ``pairs``.

    Resumes from ``output/checkpoints/last.ckpt`` when a previous run left one (unless
    ``fresh``). Writes :data:`OUTPUTS` into ``output`` (each atomically) and returns the
    summary (also ``summary.json``).
    """
    import lightning as L

    from kstereo.inference.pipeline import StereoPipeline
    from kstereo.inference.weights import save_weights, shipped_weights

    start = time.perf_counter()
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    a = cfg.adapt
    source = Path(a.checkpoint) if a.checkpoint else shipped_weights()
    pipeline = StereoPipeline.from_checkpoint(source, 160, grey=bool(a.grey))
    data = AdaptationData(pairs, pipeline, cfg.data.rows, cfg.data.bands, cfg.data.steps, cfg.seed,
                          progress=lambda i, n, name: _say(f"prepared {i + 1}/{n}: {name}"))  # fmt: skip
    records = data.prepare()
    before = self_supervised_figures(records, pipeline, None, a.window)
    module = AdaptationModule(pipeline.refiner, list(a.train), a.lr, a.max_p_out, a.window, a.symmetric,
                              a.interpolation, a.pull_weight, a.pull_scale)  # fmt: skip
    watched_before = module.watched(records)
    history = _fit(cfg, module, data, output, fresh)
    after = self_supervised_figures(records, pipeline, module.refiner, a.window)
    meta = {
        "adapted_from": str(source),
        "adapted_on": [spec.name for spec in pairs],
        "command": command,
        "settings": OmegaConf.to_container(cfg, resolve=True),
        "levels": pipeline.matcher.levels,
        "window": pipeline.matcher.window,
    }
    written = {"refiner.pt": save_weights(source, output / "refiner.pt", meta, state_changes=module.adapted_state())}
    summary = {
        "pairs": len(pairs),
        "epochs": len(history),
        "before": pooled(before),
        "after": pooled(after),
        "watched_before": watched_before,
        "per_pair": {"before": before, "after": after},
        "history": history,
    }
    return _write_outputs(cfg, output, summary, written, command, start)


def _fit(cfg: DictConfig, module: AdaptationModule, data: AdaptationData, output: Path, fresh: bool) -> list:
    """Lightning's fit of ``module`` on ``data``, resumed from ``output/checkpoints/last.ckpt``
    unless ``fresh``; returns the per-epoch history of the report callback."""
    import lightning as L
    from lightning.pytorch.callbacks import ModelCheckpoint, RichProgressBar

    from kstereo.training.checkpoint import AtomicCheckpointIO
    from kstereo.training.quiet import quiet_lightning

    bar = bool(cfg.trainer.get("enable_progress_bar", True)) and sys.stdout.isatty() and sys.stderr.isatty()
    report = AdaptationReport(output, echo=not bar)
    checkpoints = output / "checkpoints"
    callbacks = [ModelCheckpoint(dirpath=checkpoints, filename="last", save_top_k=1, every_n_epochs=1,
                                 enable_version_counter=False), report]  # fmt: skip
    if bar:
        callbacks.append(RichProgressBar())
    trainer_cfg = OmegaConf.to_container(cfg.trainer, resolve=True)
    trainer_cfg.pop("enable_progress_bar", None)
    trainer = L.Trainer(**trainer_cfg, callbacks=callbacks, logger=False, plugins=[AtomicCheckpointIO()],
                        enable_progress_bar=bar, enable_model_summary=False, default_root_dir=str(output),
                        reload_dataloaders_every_n_epochs=1, num_sanity_val_steps=0)  # fmt: skip
    last = checkpoints / "last.ckpt"
    resume = str(last) if last.is_file() and not fresh else None
    if resume:
        _say(f"resuming from {last}")
    with quiet_lightning():
        trainer.fit(module, datamodule=data, ckpt_path=resume)
    return report.history


def _write_outputs(cfg: DictConfig, output: Path, summary: dict, written: dict, command: str, start: float) -> dict:
    """The learning curves, ``report.md`` and ``summary.json`` (each atomically) beside ``written``;
    returns ``summary`` with its ``seconds`` and what was ``written``."""
    from kstereo.core.files import atomic_write

    curves = plot_adaptation_curves(summary["history"], summary["watched_before"], output / "learning_curves.png")
    if curves is not None:
        written["learning_curves.png"] = curves
    seconds = time.perf_counter() - start
    settings = dict(OmegaConf.to_container(cfg, resolve=True))
    before, after = summary["per_pair"]["before"], summary["per_pair"]["after"]
    written["report.md"] = write_report(output / "report.md", before, after, settings,
                                        curves.name if curves else None, command, seconds)  # fmt: skip
    summary = {"pairs": summary["pairs"], "seconds": seconds, **{k: v for k, v in summary.items() if k != "pairs"}}
    with atomic_write(output / "summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=1))
    written["summary.json"] = output / "summary.json"
    summary["written"] = {k: str(v) for k, v in written.items()}
    return summary
