"""How a command line ends: what it wrote, where, and the command that uses it next.

Every ``python -m kstereo.*`` command that writes files closes with the same block, so that a
user never has to look for what a run made::

    kstereo.train: wrote /home/me/runs/quick
      best checkpoint   checkpoints/best-epoch=001.ckpt
      refiner weights   refiner.pt
      validation        best epoch 1: MAE 0.412 px, density 23.1%
    next:
      python -m kstereo.refine LEFT RIGHT --checkpoint /home/me/runs/quick/refiner.pt --output result

:func:`written_lines` builds the block and :func:`print_written` prints it (on stdout: it is the
command's result, not a log line). Files that do not exist are left out, so the block never
names a file that is not there; paths inside the folder are shown relative to it, the folder
itself absolute. :func:`shell_command` quotes a command so that it can be pasted into a shell.
"""

from __future__ import annotations

import shlex
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TextIO

__all__ = ["print_written", "shell_command", "written_lines"]

PathLike = str | Path


def shell_command(*words: PathLike) -> str:
    """``words`` as one shell line, each quoted where it needs to be.

    Example:
        >>> shell_command("python", "-m", "kstereo.refine", "LEFT", "RIGHT", "--checkpoint", Path("my run/refiner.pt"))
        "python -m kstereo.refine LEFT RIGHT --checkpoint 'my run/refiner.pt'"
    """
    return " ".join(shlex.quote(str(word)) for word in words)


def _shown(path: Path, folder: Path) -> str:
    """``path`` relative to ``folder`` where it lies inside it, else absolute; folders end in ``/``."""
    path = path.resolve()
    try:
        text = str(path.relative_to(folder))
    except ValueError:
        text = str(path)
    return text + "/" if path.is_dir() else text


def written_lines(
    program: str,
    folder: PathLike,
    files: Mapping[str, PathLike | Sequence[PathLike] | None],
    notes: Mapping[str, str] | None = None,
    commands: Sequence[str] = (),
) -> list[str]:
    """The closing block of a command that wrote into ``folder``.

    Args:
        program: the command's name, e.g. ``"kstereo.train"``.
        folder: where it wrote (shown absolute, on the first line).
        files: a label per file (or per list of files), e.g. ``{"best checkpoint": path}``;
            relative paths are taken inside ``folder``. Entries that are ``None`` or do not
            exist are left out; a list keeps its existing files, on one line.
        notes: further labelled lines that are not files (a figure, a count).
        commands: the commands that use what was written, listed under ``next:``.

    Returns:
        The lines, without newlines.

    Example:
        >>> import tempfile
        >>> folder = Path(tempfile.mkdtemp())
        >>> _ = (folder / "refiner.pt").write_bytes(b"")
        >>> lines = written_lines(
        ...     "kstereo.train", folder, {"refiner weights": "refiner.pt", "last checkpoint": "gone.ckpt"},
        ...     {"validation": "MAE 0.41 px"}, ["python -m kstereo.refine LEFT RIGHT"])
        >>> lines[0] == f"kstereo.train: wrote {folder.resolve()}"
        True
        >>> for line in lines[1:]:
        ...     print(line)
          refiner weights  refiner.pt
          validation       MAE 0.41 px
        next:
          python -m kstereo.refine LEFT RIGHT
    """
    folder = Path(folder).resolve()
    rows: list[tuple[str, str]] = []
    for label, entry in files.items():
        if entry is None:
            continue
        paths = [entry] if isinstance(entry, str | Path) else list(entry)
        found = [folder / path for path in map(Path, paths) if (folder / path).exists()]
        if found:
            rows.append((label, ", ".join(_shown(path, folder) for path in found)))
    rows += list((notes or {}).items())
    width = max((len(label) for label, _ in rows), default=0)
    lines = [f"{program}: wrote {folder}"]
    lines += [f"  {label:<{width}}  {text}" for label, text in rows]
    if commands:
        lines += ["next:", *(f"  {command}" for command in commands)]
    return lines


def print_written(
    program: str,
    folder: PathLike,
    files: Mapping[str, PathLike | Sequence[PathLike] | None],
    notes: Mapping[str, str] | None = None,
    commands: Sequence[str] = (),
    stream: TextIO | None = None,
) -> None:
    """Print :func:`written_lines` on ``stream`` (default: stdout) and flush it.

    Example:
        >>> import tempfile
        >>> print_written("kstereo.evaluate", tempfile.mkdtemp(), {"report": "report.md"})  # doctest: +ELLIPSIS
        kstereo.evaluate: wrote ...
    """
    stream = stream if stream is not None else sys.stdout
    print("\n".join(written_lines(program, folder, files, notes, commands)), file=stream, flush=True)
