"""Frame-pair sources: what yields ``(left, right, calibration)``, and the one for image files."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import NamedTuple

import torch

from kstereo.inference.geometry import StereoCalibration

__all__ = ["FilePairs", "FramePair", "PairSource", "SourceError"]


class SourceError(ValueError):
    """A source cannot deliver rectified pairs: no device, a wrong file, missing or unrectified streams."""


class FramePair(NamedTuple):
    """One rectified pair: ``left``, ``right`` :math:`(1, C, H, W)` in [0, 1] and its ``calibration``.

    ``calibration`` is a :class:`~kstereo.inference.geometry.StereoCalibration` (baseline in
    metres for a camera) or ``None`` where the source does not know it.
    """

    left: torch.Tensor
    right: torch.Tensor
    calibration: StereoCalibration | None


class PairSource:
    """Base of the sources: iterating yields :class:`FramePair`, :meth:`named` adds each pair's name.

    A source is a context manager; :meth:`close` releases what it holds (a device, a file).
    Subclasses implement :meth:`named`.

    Example:
        >>> class Constant(PairSource):
        ...     def named(self):
        ...         yield "only", FramePair(torch.zeros(1, 1, 2, 3), torch.ones(1, 1, 2, 3), None)
        >>> with Constant() as source:
        ...     [tuple(pair.left.shape) for pair in source]
        [(1, 1, 2, 3)]
    """

    calibration: StereoCalibration | None = None

    def named(self) -> Iterator[tuple[str, FramePair]]:
        """Yield ``(name, pair)``: the name of the pair's result folder and the pair."""
        raise NotImplementedError

    def __iter__(self) -> Iterator[FramePair]:
        for _, pair in self.named():
            yield pair

    def close(self) -> None:
        """Release the source's device or file (nothing to release by default)."""

    def __enter__(self) -> PairSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FilePairs(PairSource):
    """Pairs of image files, read as :func:`kstereo.inference.pairs.load_pair` reads them.

    Args:
        pairs: ``(left, right, name)`` triples, as :func:`~kstereo.inference.pairs.folder_pairs`
            and :func:`~kstereo.inference.pairs.list_pairs` return them.
        calibration: the rig's calibration, the same for every pair (``None``: unknown).

    Example:
        >>> import tempfile, numpy as np
        >>> from kstereo.data.io import write_image
        >>> root = Path(tempfile.mkdtemp())
        >>> for side in ("left", "right"):
        ...     (root / side).mkdir()
        ...     write_image(root / side / "0001.png", np.zeros((4, 6), np.float32))
        >>> source = FilePairs.from_folders(root / "left", root / "right")
        >>> [(name, tuple(pair.left.shape)) for name, pair in source.named()]
        [('0001', (1, 1, 4, 6))]
    """

    def __init__(
        self, pairs: Sequence[tuple[str | Path, str | Path, str]], calibration: StereoCalibration | None = None
    ) -> None:
        self.pairs = [(Path(left), Path(right), str(name)) for left, right, name in pairs]
        self.calibration = calibration

    @classmethod
    def from_folders(
        cls, left_dir: str | Path, right_dir: str | Path, calibration: StereoCalibration | None = None
    ) -> FilePairs:
        """Same-named images of two folders (see :func:`~kstereo.inference.pairs.folder_pairs`)."""
        from kstereo.inference.pairs import folder_pairs

        return cls(folder_pairs(Path(left_dir), Path(right_dir)), calibration)

    @classmethod
    def from_list(cls, path: str | Path, calibration: StereoCalibration | None = None) -> FilePairs:
        """The pairs of a ``LEFT RIGHT [NAME]`` list file (see :func:`~kstereo.inference.pairs.list_pairs`)."""
        from kstereo.inference.pairs import list_pairs

        return cls(list_pairs(Path(path)), calibration)

    def __len__(self) -> int:
        return len(self.pairs)

    def named(self) -> Iterator[tuple[str, FramePair]]:
        from kstereo.inference.pairs import load_pair

        for left_path, right_path, name in self.pairs:
            left, right = load_pair(left_path, right_path)
            yield name, FramePair(left, right, self.calibration)
