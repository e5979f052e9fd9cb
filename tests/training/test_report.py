"""kstereo.training.report: the epoch line and the learning-curve PNG."""

import math
import sys

from kstereo.training.report import EPOCH_FIELDS, format_epoch, plot_learning_curves

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def row(epoch, **values):
    return {**dict.fromkeys(EPOCH_FIELDS, 1.0), "epoch": epoch, **values}


def test_epoch_line_carries_every_value():
    line = format_epoch(
        row(4, train_loss=-0.5, val_mae=0.1234, density=0.5, sigma_in=0.5, sigma_out=6.0, seconds=12.34), 10
    )
    assert line == (
        "epoch 4/9: train loss -0.5000, val MAE 0.1234 px, density 50.0%, sigma_in/out 0.500/6.000 px, 12.3 s"
    )


def test_epoch_line_marks_missing_and_infinite_values():
    line = format_epoch(row(0, val_mae=math.inf, density=math.nan))
    assert line.startswith("epoch 0: ") and "val MAE inf px" in line and "density n/a" in line


def test_learning_curves_png(tmp_path):
    history = [row(e, val_mae=math.inf if e == 0 else 0.5) for e in range(4)]  # gaps are drawn as gaps
    path = plot_learning_curves(history, tmp_path / "curves.png")
    assert path == tmp_path / "curves.png" and path.read_bytes()[:8] == PNG_MAGIC
    assert sorted(p.name for p in tmp_path.iterdir()) == ["curves.png"]  # no temporary left


def test_learning_curves_nothing_to_plot_or_no_matplotlib(tmp_path, monkeypatch, caplog):
    assert plot_learning_curves([], tmp_path / "empty.png") is None
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)  # import fails as if not installed
    assert plot_learning_curves([row(0)], tmp_path / "curves.png") is None
    assert "matplotlib is not installed" in caplog.text and not list(tmp_path.iterdir())
