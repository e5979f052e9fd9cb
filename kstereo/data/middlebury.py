"""Middlebury 2014 (MiddEval3 layout) and scikit-image's Motorcycle scene, in one item format."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from kstereo.data.io import DataError, grey_tensor, image_tensor, read_image, read_pfm

__all__ = ["MiddleburyDataset", "motorcycle", "read_calib"]

SCALE = {"F": 1.0, "H": 2.0, "Q": 4.0}


def read_calib(path: str | Path) -> dict[str, float | list[float]]:
    """Parse ``calib.txt`` (``cam0=[f 0 cx; 0 f cy; 0 0 1]``, ``doffs``, ``baseline``, ``ndisp``...).

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "calib.txt"
        >>> _ = p.write_text("cam0=[3997.684 0 1176.728; 0 3997.684 1011.728; 0 0 1]\\ndoffs=131.111\\nndisp=280\\n")
        >>> c = read_calib(p)
        >>> c["focal"], c["ndisp"]
        (3997.684, 280.0)
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: calib.txt not found")
    out: dict[str, float | list[float]] = {}
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        if "=" not in line:
            raise DataError(f"{path}:{number}: expected 'key=value', got {line!r}")
        key, value = (part.strip() for part in line.split("=", 1))
        try:
            if value.startswith("["):
                out[key] = [float(v) for v in value.strip("[]").replace(";", " ").split()]
            else:
                out[key] = float(value)
        except ValueError as err:
            raise DataError(f"{path}:{number}: malformed value for {key}: {value!r}") from err
    if "cam0" in out:
        cam = out["cam0"]
        if not isinstance(cam, list) or len(cam) != 9:
            raise DataError(f"{path}: cam0 must be a 3x3 matrix")
        out["focal"], out["cx"], out["cy"] = cam[0], cam[2], cam[5]
    return out


class MiddleburyDataset(Dataset):
    """Scenes of ``root/training<R>/<scene>/`` (``im0.png``, ``im1.png``, ``disp0GT.pfm``, ``mask0nocc.png``).

    Items: ``left``, ``right`` (1, H, W) grey in [0, 1] (``grey=False`` keeps colour),
    ``disparity`` (1, H, W) with ``inf`` where Middlebury has no ground truth, ``nonoccluded``
    (``mask0nocc.png == 255``), ``calib`` and ``scale`` (errors x scale = full resolution).

    Args:
        root: the MiddEval3 folder, or directly a folder of scene folders.
        resolution: ``"F"``, ``"H"`` or ``"Q"``.
        split: ``"training"`` (ground truth) or ``"test"``.

    Example:
        >>> import tempfile
        >>> from kstereo.data.io import write_image, write_pfm
        >>> scene = Path(tempfile.mkdtemp()) / "trainingQ" / "Toy"
        >>> scene.mkdir(parents=True)
        >>> for name in ("im0.png", "im1.png"):
        ...     write_image(scene / name, np.random.rand(20, 30).astype(np.float32))
        >>> write_pfm(scene / "disp0GT.pfm", np.full((20, 30), 5.0, np.float32))
        >>> _ = (scene / "calib.txt").write_text("cam0=[100 0 15; 0 100 10; 0 0 1]\\ndoffs=0\\nbaseline=50\\n")
        >>> item = MiddleburyDataset(scene.parent.parent, "Q")[0]
        >>> item["name"], item["left"].shape, item["scale"], item["calib"]["baseline"]
        ('Toy', torch.Size([1, 20, 30]), 4.0, 50.0)
    """

    def __init__(self, root: str | Path, resolution: str = "Q", split: str = "training", grey: bool = True) -> None:
        if resolution not in SCALE:
            raise ValueError(f"resolution must be 'F', 'H' or 'Q', got {resolution!r}")
        root = Path(root)
        base = root / f"{split}{resolution}"
        if not base.is_dir():
            base = root
        if not base.is_dir():
            raise DataError(f"{root}: Middlebury folder not found")
        self.scenes = sorted(p for p in base.iterdir() if p.is_dir() and (p / "im0.png").is_file())
        if not self.scenes:
            raise DataError(f"{base}: no scene folders with im0.png found")
        for scene in self.scenes:
            for name in ("im1.png", "calib.txt") + (("disp0GT.pfm",) if split == "training" else ()):
                if not (scene / name).is_file():
                    raise DataError(f"{scene / name}: missing")
        self.scale, self.grey = SCALE[resolution], grey

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitem__(self, index: int) -> dict:
        scene = self.scenes[index]
        left, right = read_image(scene / "im0.png"), read_image(scene / "im1.png")
        if left.shape != right.shape:
            raise DataError(f"{scene / 'im1.png'}: size {right.shape} differs from im0.png's {left.shape}")
        to = grey_tensor if self.grey else image_tensor
        item = {
            "name": scene.name,
            "left": to(left),
            "right": to(right),
            "calib": read_calib(scene / "calib.txt"),
            "scale": self.scale,
        }
        gt_path = scene / "disp0GT.pfm"
        if gt_path.is_file():
            gt = read_pfm(gt_path)
            if gt.shape != left.shape[:2]:
                raise DataError(f"{gt_path}: size {gt.shape} does not match im0.png's {left.shape[:2]}")
            item["disparity"] = _disparity_tensor(gt)
        mask_path = scene / "mask0nocc.png"
        if mask_path.is_file():
            item["nonoccluded"] = torch.from_numpy(read_image(mask_path) >= 254.5 / 255)[None]
        return item


def _disparity_tensor(disparity: np.ndarray) -> torch.Tensor:
    """A ground-truth map as (1, H, W) float32 with ``inf`` wherever it is unknown (inf or NaN)."""
    return torch.from_numpy(np.where(np.isfinite(disparity), disparity, np.inf).astype(np.float32))[None]


def motorcycle(grey: bool = True) -> dict:
    """scikit-image's Motorcycle (Middlebury 2014, quarter resolution, 500x741) as an item.

    Its ground truth marks unknown pixels with ``+inf``. No non-occlusion mask ships with
    it, so ``nonoccluded`` is absent and every finite ground-truth pixel counts.
    """
    from skimage import data

    left, right, disp = data.stereo_motorcycle()
    to = grey_tensor if grey else image_tensor
    return {
        "name": "Motorcycle_Q",
        "left": to(left.astype(np.float32) / 255),
        "right": to(right.astype(np.float32) / 255),
        "disparity": _disparity_tensor(disp),
        "scale": 4.0,
    }
