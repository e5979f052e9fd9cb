"""Atomic writes: a file or folder appears whole under its name, or not at all."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_write"]


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink(missing_ok=True)


@contextmanager
def atomic_write(path: str | Path, *, directory: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; move it onto ``path`` only if the block succeeds.

    A kill or an error inside the block leaves ``path`` as it was (the temporary is removed on
    errors), so readers never see half a checkpoint, cache record or result folder. The
    temporary keeps the target's suffix (writers that pick a format by suffix still work) and
    carries the process id (several processes may write the same cache). A file is synced to
    disk before the rename; an existing target folder is replaced.

    Args:
        path: the file or folder to write.
        directory: create the temporary as an empty folder to fill (default: a file path,
            not created).

    Example:
        >>> import tempfile
        >>> target = Path(tempfile.mkdtemp()) / "record.txt"
        >>> with atomic_write(target) as tmp:
        ...     _ = tmp.write_text("complete")
        >>> target.read_text()
        'complete'
        >>> try:
        ...     with atomic_write(target) as tmp:
        ...         _ = tmp.write_text("half")
        ...         raise RuntimeError("killed")
        ... except RuntimeError:
        ...     pass
        >>> target.read_text(), sorted(p.name for p in target.parent.iterdir())
        ('complete', ['record.txt'])
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    _remove(tmp)  # a leftover of a killed run of the same process id
    if directory:
        tmp.mkdir()
    try:
        yield tmp
        if tmp.is_file():
            with open(tmp, "rb") as handle:
                os.fsync(handle.fileno())
        elif path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)  # os.replace cannot replace a non-empty folder
        os.replace(tmp, path)
    except BaseException:
        _remove(tmp)
        raise
