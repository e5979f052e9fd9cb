"""The end of a training run: its weights exported, and the lines that say what it made.

A run writes Lightning checkpoints (the best validated MAE, and the latest epoch) into
``run_dir/checkpoints``. :func:`finish_run` also exports the best one as ``run_dir/refiner.pt``:
the small weights file :mod:`kstereo.inference.weights` reads, which, unlike a checkpoint,
carries the matcher settings the refiner was trained with. It then prints the run's closing
block (:func:`~kstereo.core.report_lines.print_written`): both checkpoints, the weights, the
learning curves, the validation figures of the best and the last epoch, and the
``python -m kstereo.refine`` command that uses the weights.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from kstereo.core.report_lines import print_written, shell_command

__all__ = ["WEIGHTS_FILE", "checkpoint_paths", "finish_run", "validation_notes"]

#: The exported weights, in the run folder.
WEIGHTS_FILE = "refiner.pt"


def checkpoint_paths(callbacks: Sequence) -> tuple[Path | None, Path | None]:
    """``(best, last)``: the checkpoint of the best monitored value and the latest one written,
    from a trainer's ``ModelCheckpoint`` callbacks (``None`` where there is none on disk)."""
    best = last = None
    for callback in callbacks:
        if getattr(callback, "monitor", None) is not None:
            best = callback.best_model_path or best
        else:
            last = callback.last_model_path or callback.best_model_path or last
    found = [Path(path) if path and Path(path).is_file() else None for path in (best, last)]
    return found[0], found[1]


def validation_notes(history: Sequence[Mapping[str, float]]) -> dict[str, str]:
    """The validated MAE and density of the best and the last validated epoch of an
    :class:`~kstereo.training.callbacks.EpochReport` history.

    Example:
        >>> history = [{"epoch": 0.0, "val_mae": 0.52, "density": 0.21},
        ...            {"epoch": 1.0, "val_mae": 0.61, "density": 0.3}]
        >>> for label, text in validation_notes(history).items():
        ...     print(f"{label}: {text}")
        best validation: epoch 0: MAE 0.520 px, density 21.0%
        last validation: epoch 1: MAE 0.610 px, density 30.0%
        >>> validation_notes([{"epoch": 0.0, "val_mae": float("nan"), "density": float("nan")}])
        {}
    """
    scored = [row for row in history if math.isfinite(row.get("val_mae", math.nan))]
    if not scored:
        return {}

    def figures(row: Mapping[str, float]) -> str:
        return f"epoch {int(row['epoch'])}: MAE {row['val_mae']:.3f} px, density {100 * row['density']:.1f}%"

    best = min(scored, key=lambda row: row["val_mae"])
    return {"best validation": figures(best), "last validation": figures(scored[-1])}


def _export(checkpoint: Path, run_dir: Path, data, notes: Mapping[str, str], command: str) -> Path:
    """``checkpoint`` as ``run_dir/refiner.pt``, with the matcher settings of ``data``."""
    from kstereo.inference.weights import save_weights

    meta = {
        "command": command,
        "checkpoint": str(checkpoint),
        "window": int(data.window),
        "levels": int(data.levels),
        "max_disparity": int(data.max_disparity),
        "validation": dict(notes),
    }
    return save_weights(checkpoint, run_dir / WEIGHTS_FILE, meta=meta)


def finish_run(trainer, cfg, command: str = "python -m kstereo.train") -> Path | None:
    """Export the run's best checkpoint (else its last) as ``run_dir/refiner.pt`` and print what
    the run wrote; only on the global-zero process. Returns the weights' path (``None`` on
    other processes, or when no checkpoint was written)."""
    from kstereo.training.callbacks import CURVES_FILE, LOG_FILE, EpochReport

    if not trainer.is_global_zero:
        return None
    run_dir = Path(cfg.run_dir)
    best, last = checkpoint_paths(trainer.checkpoint_callbacks)
    reports = [callback for callback in trainer.callbacks if isinstance(callback, EpochReport)]
    notes = validation_notes(reports[0].history) if reports else {}
    weights = _export(best or last, run_dir, cfg.data, notes, command) if (best or last) else None
    commands = []
    if weights is not None:
        refine = ["python", "-m", "kstereo.refine", "LEFT", "RIGHT", "--max-disparity", int(cfg.data.max_disparity)]
        commands.append(shell_command(*refine, "--checkpoint", weights.resolve(), "--output", "result"))
    files = {
        "best checkpoint": best,
        "last checkpoint": last,
        "refiner weights": weights,
        "learning curves": run_dir / CURVES_FILE,
        "log": run_dir / LOG_FILE,
    }
    print_written("kstereo.train", run_dir, files, notes, commands)
    return weights
