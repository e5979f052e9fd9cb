"""Surface albedo textures as functions of the 3D surface point: identical in both views, never warped.

Each object carries a texture frame (a rotation and an origin) and a kind:

- ``waves``: four weak 3D sinusoids (the renderer's original texture);
- ``flat``: no texture at all (textureless surfaces);
- ``photo``: a natural photograph shipped in scikit-image's wheel, tiled mirror-wise;
- ``stripes``, ``checker``, ``bricks``: repetitive patterns, the classic cause of wrong
  passive matches.

A hit point is expressed in the object's frame and projected onto the plane of the frame axis
closest to its normal (hard triplanar mapping: a box face gets its own planar map, the
background plane a single one), then looked up at the object's scale. Photographs go through
``grid_sample`` (bilinear), the repetitive patterns are closed-form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import torch
import torch.nn.functional as F

__all__ = [
    "HELD_OUT_PHOTOS",
    "PHOTOS",
    "TEXTURE_KINDS",
    "TRAINING_PHOTOS",
    "Textures",
    "is_photo",
    "load_photo",
    "photo_files",
    "modulate",
    "pattern_value",
]

TEXTURE_KINDS = ("waves", "flat", "photo", "stripes", "checker", "bricks")

#: Photographs in scikit-image's wheel that load offline (no pooch download). Motorcycle is
#: left out on purpose: it is the real evaluation scene.
TRAINING_PHOTOS = (
    "camera", "brick", "grass", "gravel", "moon", "text", "coins", "page", "clock", "cell",
    "hubble_deep_field", "immunohistochemistry",
)  # fmt: skip
#: Photographs the training distribution never sees: the evaluation profiles texture with these.
HELD_OUT_PHOTOS = ("astronaut", "coffee", "chelsea", "rocket", "retina")
PHOTOS = TRAINING_PHOTOS + HELD_OUT_PHOTOS
#: Image files a folder of the user's own photographs contributes (:func:`photo_files`).
PHOTO_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")


def is_photo(name: str) -> bool:
    """Whether ``name`` is a photograph :func:`load_photo` reads: one of :data:`PHOTOS`, or an
    image file (:data:`PHOTO_SUFFIXES`) that exists.

    Example:
        >>> is_photo("camera"), is_photo("no_such_photo.png")
        (True, False)
    """
    from pathlib import Path

    return name in PHOTOS or (Path(name).suffix.lower() in PHOTO_SUFFIXES and Path(name).is_file())


def photo_files(folder) -> tuple[str, ...]:
    """The image files under ``folder`` (recursively, sorted): a folder of the user's own photos
    (e.g. ``shared/real/unlabelled``: both views of each scene) as photo textures.

    Raises:
        ValueError: the folder does not exist or holds no image file.

    Example:
        >>> import tempfile
        >>> from pathlib import Path
        >>> import numpy as np
        >>> from kstereo.data.io import write_image
        >>> folder = Path(tempfile.mkdtemp())
        >>> write_image(folder / "wall.png", np.full((8, 8, 3), 0.5, np.float32), 8)
        >>> [Path(f).name for f in photo_files(folder)]
        ['wall.png']
        >>> photo_files("no/such/folder")
        Traceback (most recent call last):
        ...
        ValueError: photo folder no/such/folder: not found
    """
    from pathlib import Path

    root = Path(folder).expanduser()
    if not root.is_dir():
        raise ValueError(f"photo folder {root}: not found")
    files = tuple(str(p.resolve()) for p in sorted(root.rglob("*")) if p.suffix.lower() in PHOTO_SUFFIXES)
    if not files:
        raise ValueError(f"photo folder {root}: no image files ({', '.join(PHOTO_SUFFIXES)})")
    return files


@dataclass
class Textures:
    """Per-object texture parameters, plane first (object ids as in :func:`~.raytrace.intersect`).

    Attributes:
        kind: (N,) index into :data:`TEXTURE_KINDS`.
        rotation: (N, 3, 3) texture frame, columns the frame axes in the world.
        origin: (N, 3) frame origin (m).
        scale: (N,) metres per photo pixel, or per pattern period.
        contrast: (N,) relative albedo modulation.
        photo: (N,) index into ``photos``.
        photos: the photograph names.
    """

    kind: torch.Tensor
    rotation: torch.Tensor
    origin: torch.Tensor
    scale: torch.Tensor
    contrast: torch.Tensor
    photo: torch.Tensor
    photos: tuple[str, ...] = ()

    def to(self, dtype: torch.dtype) -> Textures:
        """The float fields in ``dtype``."""
        return Textures(
            self.kind, self.rotation.to(dtype), self.origin.to(dtype), self.scale.to(dtype),
            self.contrast.to(dtype), self.photo, self.photos,
        )  # fmt: skip


@cache
def load_photo(name: str, max_side: int = 512) -> torch.Tensor:
    """A photograph as a (1, 3, h, w) float32 image of zero mean and unit deviation: one of
    scikit-image's (:data:`PHOTOS`), or an image file of the user's (:func:`photo_files`).

    Large photographs are area-downsampled to ``max_side``. Loaded once per process.

    Example:
        >>> photo = load_photo("camera")
        >>> photo.shape, abs(float(photo.mean())) < 1e-4, round(float(photo.std()), 3)
        (torch.Size([1, 3, 512, 512]), True, 1.0)
    """
    if not is_photo(name):
        raise ValueError(f"unknown photo {name!r}: neither an image file nor an offline photo ({', '.join(PHOTOS)})")
    import numpy as np

    if name in PHOTOS:
        import skimage.data

        image = np.asarray(getattr(skimage.data, name)(), dtype=np.float32)
        image = image / (255.0 if image.max() > 1 else 1.0)
    else:
        from kstereo.data.io import read_image

        image = read_image(name)  # float32 in [0, 1]
    tensor = torch.from_numpy(image[..., None] if image.ndim == 2 else image[..., :3]).permute(2, 0, 1)[None]
    tensor = tensor.expand(1, 3, *tensor.shape[-2:]).contiguous()
    factor = max(tensor.shape[-2:]) / max_side
    if factor > 1:
        size = (round(tensor.shape[-2] / factor), round(tensor.shape[-1] / factor))
        tensor = F.interpolate(tensor, size=size, mode="area")
    return ((tensor - tensor.mean()) / tensor.std().clamp_min(1e-6)).contiguous()


def _mirror(coord: torch.Tensor, size: int) -> torch.Tensor:
    """Mirror-tiled texel coordinate -> grid_sample's [-1, 1] (seamless tiling)."""
    t = torch.remainder(coord / size, 2.0)
    t = torch.where(t > 1, 2 - t, t)
    return 2 * t - 1


def _hash(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """A deterministic pseudo-random value in [0, 1) per integer cell ``(a, b)``."""
    return torch.frac(torch.sin(torch.remainder(12.9898 * a + 78.233 * b, 2 * math.pi)) * 43758.5453).abs()


def pattern_value(kind: str, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """A repetitive pattern in [-1, 1] at coordinates ``(u, v)`` in periods.

    Example:
        >>> u = torch.tensor([0.25, 0.75])
        >>> pattern_value("stripes", u, torch.zeros(2))
        tensor([ 1., -1.])
    """
    if kind == "stripes":
        return (2.5 * torch.sin(2 * math.pi * u)).clamp(-1, 1)
    if kind == "checker":
        return (6.0 * torch.sin(2 * math.pi * u) * torch.sin(2 * math.pi * v)).clamp(-1, 1)
    if kind == "bricks":  # bricks twice as wide as high, every other row shifted by half a brick
        row = torch.floor(v)
        x = u / 2 + 0.5 * torch.remainder(row, 2)
        col = torch.floor(x)
        mortar = (torch.frac(v) < 0.12) | (torch.frac(x) < 0.06)
        return torch.where(mortar, torch.full_like(u, -1.0), 0.2 + 0.8 * _hash(col, row))
    raise ValueError(f"unknown pattern {kind!r}")


def _plane_coords(tex: Textures, k: int, point: torch.Tensor, normal: torch.Tensor):
    """Coordinates (in texels or periods) of points on object ``k``: hard triplanar projection."""
    rot = tex.rotation[k]
    local = (point - tex.origin[k]) @ rot / tex.scale[k]
    axis = (normal @ rot).abs().argmax(-1)
    first = torch.where(axis == 0, local[:, 1], local[:, 0])
    second = torch.where(axis == 2, local[:, 1], local[:, 2])
    return first, second


def modulate(tex: Textures, obj: torch.Tensor, point: torch.Tensor, normal: torch.Tensor, albedo: torch.Tensor):
    """Albedo (N, 3) of rays hitting objects ``obj`` at ``point`` for the kinds other than ``waves``.

    ``albedo`` holds the objects' base colour (``waves`` rays already modulated) and is
    changed in place for ``flat`` (kept), ``photo`` and the repetitive kinds:
    ``albedo * (1 + contrast * value)``, clamped to [0, 1].

    Example:
        >>> tex = Textures(torch.tensor([3]), torch.eye(3)[None], torch.zeros(1, 3), torch.tensor([0.1]),
        ...                torch.tensor([0.5]), torch.tensor([0]))
        >>> point = torch.tensor([[0.025, 0.0, 1.0], [0.075, 0.0, 1.0]])
        >>> normal = torch.tensor([[0.0, 0.0, -1.0]]).expand(2, 3)
        >>> modulate(tex, torch.zeros(2, dtype=torch.long), point, normal, torch.full((2, 3), 0.5))[:, 0]
        tensor([0.7500, 0.2500])
    """
    present = torch.bincount(obj, minlength=tex.kind.shape[0]) > 0
    for k in present.nonzero().squeeze(1).tolist():
        kind = TEXTURE_KINDS[int(tex.kind[k])]
        if kind in ("waves", "flat"):
            continue
        rays = (obj == k).nonzero().squeeze(1)
        u, v = _plane_coords(tex, k, point[rays], normal[rays])
        if kind == "photo":
            photo = load_photo(tex.photos[int(tex.photo[k])]).to(point.dtype)
            grid = torch.stack([_mirror(u, photo.shape[-1]), _mirror(v, photo.shape[-2])], -1).view(1, 1, -1, 2)
            value = F.grid_sample(photo, grid, mode="bilinear", align_corners=False)[0, :, 0].T  # (M, 3)
        else:
            value = pattern_value(kind, u, v)[:, None]
        albedo[rays] = (albedo[rays] * (1 + tex.contrast[k] * value).clamp_min(0.02)).clamp(0, 1)
    return albedo
