import io
from pathlib import Path
from types import SimpleNamespace

from kstereo.core.report_lines import print_written, shell_command, written_lines
from kstereo.training.outcome import checkpoint_paths, validation_notes


def test_written_lines_name_existing_files_only(tmp_path):
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "last.ckpt").write_bytes(b"x")
    (tmp_path / "a.png").write_bytes(b"x")
    (tmp_path / "b.png").write_bytes(b"x")
    outside = tmp_path.parent / f"{tmp_path.name}_elsewhere.txt"
    outside.write_text("x")
    lines = written_lines(
        "kstereo.test",
        tmp_path,
        {
            "last checkpoint": tmp_path / "checkpoints" / "last.ckpt",  # absolute, inside: shown relative
            "best checkpoint": "checkpoints/best.ckpt",  # missing: left out
            "figures": ["a.png", "missing.png", "b.png"],  # a list keeps its existing files
            "nothing": None,
            "folder": "checkpoints",
            "elsewhere": outside,  # outside the folder: absolute
        },
        {"validation": "MAE 0.5 px"},
        ["python -m kstereo.refine LEFT RIGHT"],
    )
    assert lines[0] == f"kstereo.test: wrote {tmp_path.resolve()}"
    body = {line.split()[0]: line for line in lines[1:-2]}
    assert set(body) == {"last", "figures", "folder", "elsewhere", "validation"}
    assert body["last"].endswith("  checkpoints/last.ckpt")
    assert body["figures"].endswith("  a.png, b.png")
    assert body["folder"].endswith("  checkpoints/")
    assert body["elsewhere"].endswith(f"  {outside.resolve()}")
    assert body["validation"] == "  " + "validation".ljust(len("last checkpoint")) + "  MAE 0.5 px"  # one column
    assert lines[-2:] == ["next:", "  python -m kstereo.refine LEFT RIGHT"]


def test_written_lines_without_files_or_commands(tmp_path):
    lines = written_lines("kstereo.test", tmp_path, {"gone": "gone.txt"})
    assert lines == [f"kstereo.test: wrote {tmp_path.resolve()}"]


def test_print_written_goes_to_the_stream(tmp_path):
    (tmp_path / "report.md").write_text("x")
    stream = io.StringIO()
    print_written("kstereo.test", tmp_path, {"report": "report.md"}, stream=stream)
    assert stream.getvalue().splitlines()[1:] == ["  report  report.md"]


def test_shell_command_quotes_what_needs_it():
    assert shell_command("python", "-m", "kstereo.refine", Path("a b/l.png"), "it's") == (
        "python -m kstereo.refine 'a b/l.png' 'it'\"'\"'s'"
    )


def test_checkpoint_paths_read_the_callbacks(tmp_path):
    best, last = tmp_path / "best-epoch=001.ckpt", tmp_path / "last.ckpt"
    best.write_bytes(b"x")
    last.write_bytes(b"x")
    monitored = SimpleNamespace(monitor="val/mae_validated", best_model_path=str(best), last_model_path="")
    latest = SimpleNamespace(monitor=None, best_model_path=str(last), last_model_path="")
    assert checkpoint_paths([monitored, latest]) == (best, last)
    assert checkpoint_paths([latest]) == (None, last)
    gone = SimpleNamespace(monitor="x", best_model_path=str(tmp_path / "gone.ckpt"), last_model_path="")
    assert checkpoint_paths([gone]) == (None, None)


def test_validation_notes_pick_the_best_and_the_last_validated_epoch():
    rows = [
        {"epoch": 0.0, "val_mae": 0.5, "density": 0.25},
        {"epoch": 1.0, "val_mae": 0.4, "density": 0.3},
        {"epoch": 2.0, "val_mae": 0.45, "density": 0.35},
        {"epoch": 3.0},  # interrupted before its validation
    ]
    assert validation_notes(rows) == {
        "best validation": "epoch 1: MAE 0.400 px, density 30.0%",
        "last validation": "epoch 2: MAE 0.450 px, density 35.0%",
    }
    assert validation_notes(rows[3:]) == {}
