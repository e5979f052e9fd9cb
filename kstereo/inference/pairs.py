"""Where pairs come from: one pair of files, two folders of same-named images, or a list file."""

from __future__ import annotations

from pathlib import Path

import torch

__all__ = ["IMAGE_SUFFIXES", "folder_pairs", "list_pairs", "load_pair"]

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".tif", ".tiff", ".bmp"}


def load_pair(left_path: str | Path, right_path: str | Path) -> tuple[torch.Tensor, torch.Tensor]:
    """Two image files as a ``(1, C, H, W)`` pair in [0, 1]; the sizes and channels must agree.

    Raises:
        ValueError: the images differ in size or channels, or one is unusable (see
            :func:`kstereo.data.io.read_image`).

    Example:
        >>> import tempfile, numpy as np
        >>> from kstereo.data.io import write_image
        >>> folder = Path(tempfile.mkdtemp())
        >>> write_image(folder / "l.png", np.zeros((4, 6), np.float32))
        >>> write_image(folder / "r.png", np.ones((4, 6), np.float32))
        >>> [tuple(t.shape) for t in load_pair(folder / "l.png", folder / "r.png")]
        [(1, 1, 4, 6), (1, 1, 4, 6)]
    """
    from kstereo.data.io import image_tensor, read_image

    left, right = read_image(left_path), read_image(right_path)
    if left.shape != right.shape:
        raise ValueError(f"{right_path}: size/channels {right.shape} differ from {left_path}'s {left.shape}")
    return image_tensor(left)[None], image_tensor(right)[None]


def folder_pairs(left_dir: Path, right_dir: Path) -> list[tuple[Path, Path, str]]:
    """Images of the same file name in two folders, as ``(left, right, name)``, sorted.

    Example:
        >>> import tempfile
        >>> root = Path(tempfile.mkdtemp())
        >>> for side in ("L", "R"):
        ...     (root / side).mkdir()
        ...     _ = (root / side / "0001.png").write_bytes(b"")
        >>> [(l.parent.name, r.parent.name, name) for l, r, name in folder_pairs(root / "L", root / "R")]
        [('L', 'R', '0001')]
    """
    lefts = {p.name: p for p in left_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES}
    if not lefts:
        raise ValueError(f"{left_dir}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
    unmatched = sorted(name for name in lefts if not (right_dir / name).is_file())
    if unmatched:
        more = f" and {len(unmatched) - 3} more" if len(unmatched) > 3 else ""
        raise ValueError(f"{right_dir}: no right image for {', '.join(unmatched[:3])}{more}")
    return [(lefts[n], right_dir / n, Path(n).stem) for n in sorted(lefts)]


def list_pairs(path: Path) -> list[tuple[Path, Path, str]]:
    """Pairs of a list file: ``LEFT RIGHT [NAME]`` per line, ``#`` comments, paths relative to it.

    Example:
        >>> import tempfile
        >>> listing = Path(tempfile.mkdtemp()) / "pairs.txt"
        >>> _ = listing.write_text("# left right name\\na/l.png a/r.png first\\nb/l.png b/r.png\\n")
        >>> [(str(l.relative_to(listing.parent)), name) for l, _, name in list_pairs(listing)]
        [('a/l.png', 'first'), ('b/l.png', 'l')]
    """
    if not path.is_file():
        raise FileNotFoundError(f"{path}: pair list not found")
    pairs, names = [], set()
    for number, line in enumerate(path.read_text().splitlines(), 1):
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        if len(fields) not in (2, 3):
            raise ValueError(f"{path}:{number}: expected 'LEFT RIGHT [NAME]', got {line.strip()!r}")
        left, right = (path.parent / f for f in fields[:2])
        name = fields[2] if len(fields) == 3 else left.stem
        if name in names:
            raise ValueError(f"{path}:{number}: output name {name!r} used twice (add a NAME column)")
        names.add(name)
        pairs.append((left, right, name))
    if not pairs:
        raise ValueError(f"{path}: no pairs listed")
    return pairs
