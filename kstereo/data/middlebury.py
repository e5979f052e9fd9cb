"""Middlebury 2014 (MiddEval3 layout) and scikit-image's Motorcycle scene, in one item format."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from kstereo.data.io import DataError, grey_tensor, image_tensor, read_image, read_pfm

__all__ = ["MiddleburyDataset", "downsample_disparity", "motorcycle", "read_calib", "scaled_ndisp"]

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
    """Middlebury 2014 scenes, from either of its two layouts.

    - MiddEval3 (the benchmark): ``root/training<R>/<scene>/`` with ``im0.png``, ``im1.png``,
      ``disp0GT.pfm``, ``mask0nocc.png`` and ``calib.txt``, already at resolution ``R``;
    - the 2014 scene folders (``root/<scene>/`` with ``im0.png``, ``im1.png``, ``disp0.pfm``
      and ``calib.txt``, e.g. ``Adirondack-perfect``): full size, so ``H`` and ``Q``
      average 2x2 or 4x4 pixel blocks of the images and of the ground truth
      (:func:`downsample_disparity`).

    Items: ``left``, ``right`` (1, H, W) grey in [0, 1] (``grey=False`` keeps colour),
    ``disparity`` (1, H, W) with ``inf`` where Middlebury has no ground truth, ``nonoccluded``
    (``mask0nocc.png == 255``, where the scene has one), ``calib``, ``scale`` (errors x scale =
    full resolution) and ``max_disparity``: the scene's ``ndisp`` scaled to the images' width
    (from ``calib.txt``'s ``width``, or the stored images') and rounded up, or ``None`` where
    ``calib.txt`` has no ``ndisp``.

    Args:
        root: the MiddEval3 folder, or directly a folder of scene folders.
        resolution: ``"F"``, ``"H"`` or ``"Q"``.
        split: ``"training"`` (ground truth) or ``"test"``.
        grey: convert the frames to grey.

    Raises:
        DataError: no scene folders, a scene without ``im1.png``, ``calib.txt`` or ground truth,
            or sizes that do not agree; the message names the file.

    Example:
        >>> import tempfile
        >>> from kstereo.data.io import write_image, write_pfm
        >>> scene = Path(tempfile.mkdtemp()) / "trainingQ" / "Toy"
        >>> scene.mkdir(parents=True)
        >>> for name in ("im0.png", "im1.png"):
        ...     write_image(scene / name, np.random.rand(20, 30).astype(np.float32))
        >>> write_pfm(scene / "disp0GT.pfm", np.full((20, 30), 5.0, np.float32))
        >>> _ = (scene / "calib.txt").write_text("cam0=[100 0 15; 0 100 10; 0 0 1]\\nbaseline=50\\nndisp=9\\n")
        >>> item = MiddleburyDataset(scene.parent.parent, "Q")[0]
        >>> item["name"], item["left"].shape, item["scale"], item["calib"]["baseline"], item["max_disparity"]
        ('Toy', torch.Size([1, 20, 30]), 4.0, 50.0, 9)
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
            raise DataError(
                f"{base}: no scene folders with im0.png found (expected <scene>/im0.png, im1.png, calib.txt)"
            )
        for scene in self.scenes:
            for name in ("im1.png", "calib.txt"):
                if not (scene / name).is_file():
                    raise DataError(f"{scene / name}: missing")
            if split == "training" and _ground_truth_file(scene) is None:
                raise DataError(f"{scene}: no ground truth (disp0GT.pfm of MiddEval3, or disp0.pfm of the 2014 scenes)")
        self.resolution, self.scale, self.grey = resolution, SCALE[resolution], grey

    def __len__(self) -> int:
        return len(self.scenes)

    def factor(self, index: int) -> int:
        """How many stored pixels one evaluated pixel spans per side: 1 for MiddEval3's files,
        2 (H) or 4 (Q) for the 2014 full-size scene folders."""
        gt = _ground_truth_file(self.scenes[index])
        return int(self.scale) if gt is not None and gt.name == "disp0.pfm" else 1

    def __getitem__(self, index: int) -> dict:
        scene, factor = self.scenes[index], self.factor(index)
        left, right = read_image(scene / "im0.png"), read_image(scene / "im1.png")
        if left.shape != right.shape:
            raise DataError(f"{scene / 'im1.png'}: size {right.shape} differs from im0.png's {left.shape}")
        calib = read_calib(scene / "calib.txt")
        to = grey_tensor if self.grey else image_tensor
        item = {
            "name": scene.name,
            "left": to(_block_mean(left, factor)),
            "right": to(_block_mean(right, factor)),
            "calib": calib,
            "scale": self.scale,
            "max_disparity": scaled_ndisp(calib, left.shape[1], factor),
        }
        gt_path = _ground_truth_file(scene)
        if gt_path is not None:
            gt = read_pfm(gt_path)
            if gt.shape != left.shape[:2]:
                raise DataError(f"{gt_path}: size {gt.shape} does not match im0.png's {left.shape[:2]}")
            item["disparity"] = _disparity_tensor(downsample_disparity(gt, factor))
        mask_path = scene / "mask0nocc.png"
        if mask_path.is_file():
            mask = read_image(mask_path) >= 254.5 / 255
            item["nonoccluded"] = torch.from_numpy(_block_mean(mask.astype(np.float32), factor) == 1.0)[None]
        return item


def _ground_truth_file(scene: Path) -> Path | None:
    for name in ("disp0GT.pfm", "disp0.pfm"):
        if (scene / name).is_file():
            return scene / name
    return None


def scaled_ndisp(calib: dict, stored_width: int, factor: int = 1) -> int | None:
    """``calib.txt``'s ``ndisp`` at the width a scene is evaluated at, rounded up.

    ``ndisp`` holds for ``calib["width"]`` (the stored images' width where ``calib.txt`` does
    not say); the images are evaluated at ``stored_width / factor``.

    Example:
        >>> scaled_ndisp({"ndisp": 290.0, "width": 2880.0}, 2880, factor=4), scaled_ndisp({"ndisp": 73.0}, 718)
        (73, 73)
        >>> scaled_ndisp({"ndisp": 290.0, "width": 2880.0}, 720)  # a full-size calib.txt beside quarter images
        73
    """
    if "ndisp" not in calib:
        return None
    width = float(calib.get("width", stored_width))
    return math.ceil(float(calib["ndisp"]) * stored_width / width / factor - 1e-9)


def _block_mean(image: np.ndarray, factor: int) -> np.ndarray:
    """Mean of ``factor x factor`` pixel blocks (the last rows and columns that fill no block dropped)."""
    if factor == 1:
        return image
    h, w = image.shape[0] // factor * factor, image.shape[1] // factor * factor
    blocks = image[:h, :w].reshape(h // factor, factor, w // factor, factor, *image.shape[2:])
    return blocks.mean(axis=(1, 3))


def downsample_disparity(disparity: np.ndarray, factor: int) -> np.ndarray:
    """A full-size ground truth at ``1/factor`` of its size: each ``factor x factor`` block's
    mean disparity divided by ``factor``, the disparity at the block's centre on a plane.

    Blocks with an unknown pixel, or spanning more than 1 px of the smaller map's disparity
    (a depth edge), are unknown (``inf``).

    Example:
        >>> d = np.array([[8.0, 8.5, 20.0, 20.0, 10.0, 30.0], [8.0, 9.5, 20.0, np.inf, 10.0, 30.0]], np.float32)
        >>> downsample_disparity(d, 2).tolist()  # a plane, an unknown pixel, a depth edge
        [[4.25, inf, inf]]
    """
    if factor == 1:
        return disparity
    h, w = disparity.shape[0] // factor * factor, disparity.shape[1] // factor * factor
    blocks = disparity[:h, :w].reshape(h // factor, factor, w // factor, factor).astype(np.float64)
    finite = np.isfinite(blocks).all(axis=(1, 3))
    safe = np.where(np.isfinite(blocks), blocks, 0.0)
    spread = safe.max(axis=(1, 3)) - np.where(np.isfinite(blocks), blocks, np.inf).min(axis=(1, 3))
    known = finite & (spread <= factor)
    return np.where(known, safe.mean(axis=(1, 3)) / factor, np.inf).astype(np.float32)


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
