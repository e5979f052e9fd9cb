"""Active-Passive SimStereo layout reader (also reads what :mod:`kstereo.data.render` writes),
and the held-out validation scenes of a set that ships no ``validation/`` split."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from kstereo.data.io import DataError, grey_tensor, read_image, read_pfm

__all__ = ["MODALITIES", "ApStereoDataset", "holdout_names", "scene_of"]

#: The frames of a scene: the active grey (NIR) ones and the passive colour (RGB) ones.
MODALITIES = ("nir", "rgb")

_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
#: Public loaders of the real set treat 0 < d < 5000 as valid ground truth.
VALID_RANGE = (0.0, 5000.0)


def _channels_first(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) -> (3, H, W); a grey (H, W) frame is repeated to three channels."""
    return image.transpose(2, 0, 1)[:3] if image.ndim == 3 else np.repeat(image[None], 3, 0)


class ApStereoDataset(Dataset):
    """Pairs of ``root/split``: ``nirColormanaged`` (active), ``rgbColormanaged`` (passive), ``pfmDisp``.

    Each item is a dict: ``left``, ``right`` (1, H, W) float in [0, 1] (the active NIR frames,
    converted to grey if stored in colour; ``modality="rgb"`` gives the passive (3, H, W)
    frames instead), ``disparity`` (1, H, W) float with ``inf`` outside ``0 < d < 5000``,
    ``name``, and, where the renderer wrote them, ``occlusion`` and ``shadow`` bool masks.

    Args:
        root: dataset root holding the split folders.
        split: ``"training"``, ``"test"`` (real set) or ``"validation"`` (rendered).
        modality: ``"nir"`` (active) or ``"rgb"`` (passive).

    Raises:
        DataError: missing folders, a pair with a missing half or no disparity, files that
            cannot be read or sizes that do not agree; the message names the file.

    Example:
        >>> import tempfile
        >>> from kstereo.data.render import RenderConfig, write_split
        >>> root = tempfile.mkdtemp()
        >>> tiny = RenderConfig(height=32, width=48, min_disparity=2, max_disparity=8, supersample=1)
        >>> _ = write_split(root, 2, "validation", config=tiny, progress=False)
        >>> data = ApStereoDataset(root, "validation")
        >>> len(data), data[0]["left"].shape, data[0]["disparity"].shape
        (2, torch.Size([1, 32, 48]), torch.Size([1, 32, 48]))
    """

    def __init__(self, root: str | Path, split: str = "training", modality: str = "nir") -> None:
        if modality not in MODALITIES:
            raise ValueError(f"modality must be 'nir' or 'rgb', got {modality!r}")
        self.root = Path(root)
        self.split = split
        self.modality = modality
        base = self.root / split
        if not base.is_dir():
            raise DataError(f"{base}: split folder not found (expected {self.root}/{split}/nirColormanaged, ...)")
        self.image_dir = base / ("nirColormanaged" if modality == "nir" else "rgbColormanaged")
        self.disp_dir = base / "pfmDisp"
        self.mask_dir = base / "masks"
        for folder in (self.image_dir, self.disp_dir):
            if not folder.is_dir():
                raise DataError(f"{folder}: folder not found")
        lefts = sorted(
            p for p in self.image_dir.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES and p.stem.endswith("_left")
        )
        if not lefts:
            raise DataError(f"{self.image_dir}: no '<scene>_<n>_left.png/.jpg' frames found")
        self.items = []
        for left in lefts:
            name = left.stem[: -len("_left")]
            right = left.with_name(f"{name}_right{left.suffix}")
            disp = self.disp_dir / f"{name}_left.pfm"
            if not right.is_file():
                raise DataError(f"{right}: right frame missing for {left.name}")
            if not disp.is_file():
                raise DataError(f"{disp}: disparity missing for {left.name}")
            self.items.append((name, left, right, disp))

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> dict:
        name, left_path, right_path, disp_path = self.items[index]
        left, right = read_image(left_path), read_image(right_path)
        if left.shape != right.shape:
            raise DataError(f"{right_path}: size {right.shape} differs from the left frame's {left.shape}")
        if self.modality == "nir":
            left, right = grey_tensor(left), grey_tensor(right)
        else:
            left, right = (
                torch.from_numpy(np.ascontiguousarray(_channels_first(im), np.float32)) for im in (left, right)
            )
        disparity = read_pfm(disp_path)
        if disparity.ndim != 2 or disparity.shape != left.shape[-2:]:
            raise DataError(
                f"{disp_path}: disparity of size {disparity.shape} does not match the frames' {left.shape[-2:]}"
            )
        disparity = np.where((disparity > VALID_RANGE[0]) & (disparity < VALID_RANGE[1]), disparity, np.inf)
        item = {
            "name": name,
            "left": left,
            "right": right,
            "disparity": torch.from_numpy(disparity.astype(np.float32))[None],
        }
        for mask in ("occlusion", "shadow"):
            path = self.mask_dir / f"{name}_{mask}.png"
            if path.is_file():
                item[mask] = torch.from_numpy(read_image(path) > 0.5)[None]
        return item


def scene_of(name: str) -> str:
    """The scene a frame belongs to: its name without the trailing ``_<n>`` frame number.

    Example:
        >>> scene_of("kitchen_12"), scene_of("scene0000001_0"), scene_of("plain")
        ('kitchen', 'scene0000001', 'plain')
    """
    head, sep, tail = name.rpartition("_")
    return head if sep and head and tail.isdigit() else name


def _digest(text: str) -> str:
    return hashlib.sha1(text.encode()).hexdigest()


def holdout_names(names: Sequence[str], count: int) -> list[str]:
    """The frames held out for validation: whole scenes, at least ``count`` frames.

    Scenes (:func:`scene_of`) are taken in the order of a hash of their names until ``count``
    frames are held out, so the choice depends on the names only (not on the listing order,
    the machine or a seed) and no scene has frames on both sides. Where every frame belongs
    to one scene, single frames are held out instead, in the same hash order.

    Args:
        names: the frame names of the training split.
        count: how many frames to hold out at least.

    Raises:
        ValueError: ``count`` is below 1, or holding out ``count`` frames would leave no
            frame to train on.

    Example:
        >>> names = ["a_0", "a_1", "b_0", "b_1", "c_0"]
        >>> holdout_names(names, 1), holdout_names(names, 2)  # whole scenes: a_0 comes with a_1
        (['c_0'], ['a_0', 'a_1', 'c_0'])
        >>> holdout_names(names[::-1], 2) == holdout_names(names, 2)
        True
    """
    if count < 1:
        raise ValueError(f"data.val_scenes must be at least 1, got {count}")
    groups: dict[str, list[str]] = {}
    for name in sorted(names):
        groups.setdefault(scene_of(name), []).append(name)
    if len(groups) == 1:  # one scene: hold out frames
        groups = {name: [name] for name in names}
    held: list[str] = []
    for scene in sorted(groups, key=_digest):
        if len(held) >= count:
            break
        held += groups[scene]
    if len(held) >= len(names):
        raise ValueError(
            f"holding out {count} validation frame(s) (whole scenes) leaves none of the {len(names)} training "
            f"frames in {len(groups)} scene(s) to train on: lower data.val_scenes or set data.val_split=test"
        )
    return sorted(held)
