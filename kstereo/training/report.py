"""What a training run says about itself: the per-epoch line and the learning-curve figure."""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from kstereo.core.files import atomic_write

__all__ = ["EPOCH_FIELDS", "format_epoch", "plot_learning_curves"]

log = logging.getLogger(__name__)

#: The values of one epoch, as :class:`~kstereo.training.callbacks.EpochReport` records them.
EPOCH_FIELDS = ("epoch", "train_loss", "val_mae", "density", "sigma_in", "sigma_out", "seconds")


def _number(value: float, spec: str, unit: str = "") -> str:
    # NaN marks a value the epoch did not produce (no validation run, every batch skipped)
    return "n/a" if math.isnan(value) else f"{value:{spec}}{unit}"


def format_epoch(row: Mapping[str, float], max_epochs: int | None = None) -> str:
    """One line for one epoch: train loss, validated MAE, density, the two sigmas and the time.

    Epochs count from 0, as in ``metrics.csv``, the checkpoint names and ``e_t`` / ``e_f``.

    Args:
        row: the epoch's values, keyed by :data:`EPOCH_FIELDS`; missing ones read NaN.
        max_epochs: the run's length, shown as the last epoch's index.

    Example:
        >>> row = {"epoch": 3, "train_loss": 1.5, "val_mae": 0.141, "density": 0.519,
        ...        "sigma_in": 0.25, "sigma_out": 8.0, "seconds": 61.2}
        >>> format_epoch(row, max_epochs=30)
        'epoch 3/29: train loss 1.5000, val MAE 0.1410 px, density 51.9%, sigma_in/out 0.250/8.000 px, 61.2 s'
        >>> format_epoch({"epoch": 0})
        'epoch 0: train loss n/a, val MAE n/a, density n/a, sigma_in/out n/a/n/a px, n/a s'
    """
    value = {name: float(row.get(name, math.nan)) for name in EPOCH_FIELDS}
    last = f"/{max_epochs - 1}" if max_epochs else ""
    return (
        f"epoch {int(value['epoch'])}{last}: "
        f"train loss {_number(value['train_loss'], '.4f')}, "
        f"val MAE {_number(value['val_mae'], '.4f', ' px')}, "
        f"density {_number(100 * value['density'], '.1f', '%')}, "
        f"sigma_in/out {_number(value['sigma_in'], '.3f')}/{_number(value['sigma_out'], '.3f')} px, "
        f"{_number(value['seconds'], '.1f')} s"
    )


def _series(history: Sequence[Mapping[str, float]], name: str) -> list[float]:
    # non-finite values (no validated pixel gives an infinite MAE) leave a gap in the curve
    values = [float(row.get(name, math.nan)) for row in history]
    return [v if math.isfinite(v) else math.nan for v in values]


def _draw(figure, history: Sequence[Mapping[str, float]]) -> None:
    from matplotlib.ticker import MaxNLocator

    epochs = _series(history, "epoch")
    panels = figure.subplots(2, 2, sharex=True).ravel()
    panels[0].plot(epochs, _series(history, "train_loss"), marker=".")
    panels[0].set_ylabel("train loss (epoch mean)")
    panels[1].plot(epochs, _series(history, "val_mae"), marker=".", color="C1")
    panels[1].set_ylabel("val MAE on validated pixels (px)")
    panels[2].plot(epochs, [100 * v for v in _series(history, "density")], marker=".", color="C2")
    panels[2].set_ylabel("val density (%)")
    panels[3].plot(epochs, _series(history, "sigma_in"), marker=".", label="sigma_in")
    panels[3].plot(epochs, _series(history, "sigma_out"), marker=".", label="sigma_out")
    panels[3].set_yscale("log")
    panels[3].set_ylabel("sigma (px)")
    panels[3].legend()
    for panel in panels:
        panel.grid(alpha=0.3)
        panel.xaxis.set_major_locator(MaxNLocator(integer=True))
    for panel in panels[2:]:
        panel.set_xlabel("epoch")


def plot_learning_curves(history: Sequence[Mapping[str, float]], path: str | Path) -> Path | None:
    """Write train loss, validated MAE, density and the sigmas against the epoch as a PNG.

    Uses matplotlib's Agg renderer without pyplot, so it neither needs a display nor changes
    the caller's backend. The file is written atomically.

    Args:
        history: one mapping per epoch, keyed by :data:`EPOCH_FIELDS`.
        path: the PNG to write.

    Returns:
        ``path``, or ``None`` when there is nothing to plot or matplotlib is not installed.

    Example:
        >>> import tempfile
        >>> rows = [{"epoch": e, "train_loss": 2.0 - e, "val_mae": 0.3, "density": 0.5,
        ...          "sigma_in": 1.0, "sigma_out": 8.0, "seconds": 1.0} for e in range(3)]
        >>> plot_learning_curves(rows, Path(tempfile.mkdtemp()) / "curves.png").stat().st_size > 0
        True
    """
    if not history:
        return None
    try:
        from matplotlib.figure import Figure
    except ImportError:
        log.warning("matplotlib is not installed: no %s (pip install 'kstereo[plots]')", Path(path).name)
        return None
    figure = Figure(figsize=(9, 6), layout="constrained")
    _draw(figure, history)
    path = Path(path)
    with atomic_write(path) as tmp:
        figure.savefig(tmp, format="png", dpi=100)
    return path
