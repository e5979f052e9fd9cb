"""Evaluation sets as iterables of pairs: rendered test scenes, Motorcycle, Middlebury 2014 and
Active-Passive SimStereo.

Each pair is a dict with ``left``, ``right`` (C, H, W), ``disparity`` (1, H, W, ``inf``
where unknown), ``mask`` (pixels to score, or ``None``), ``scale`` (errors are multiplied by
it to report at full resolution), ``name`` and, for Middlebury, ``max_disparity`` (the
scene's search range).
"""

from __future__ import annotations

from collections.abc import Iterator

__all__ = ["apss_pairs", "middlebury_pairs", "motorcycle_pairs", "rendered_pairs"]


def rendered_pairs(
    count: int, height: int = 480, width: int = 640, profile: str = "active", split: str = "test"
) -> Iterator[dict]:
    """Rendered scenes of a render profile's test split, from seeds training never uses.

    Smaller frames scale the focal length and the disparity range with the width, so the
    scenes look the same at any size. Occluded pixels (seen by the left camera only) are not
    scored.

    Example:
        >>> pair = next(rendered_pairs(1, height=24, width=32))
        >>> pair["name"], tuple(pair["left"].shape), pair["scale"], pair["mask"].dtype
        ('active_2000000', (1, 24, 32), 1.0, torch.bool)
    """
    from kstereo.data.render import profile_pairs

    for pair in profile_pairs(profile, count, height, width, split):
        yield {**pair, "mask": ~pair["occlusion"], "scale": 1.0}


def motorcycle_pairs() -> Iterator[dict]:
    """scikit-image's Middlebury 2014 Motorcycle (quarter resolution, errors x4 to full scale)."""
    from kstereo.data.middlebury import motorcycle

    yield {**motorcycle(), "mask": None}


def middlebury_pairs(root: str, resolution: str = "Q", max_disparity: int | None = None) -> Iterator[dict]:
    """Middlebury 2014 scenes (:class:`~kstereo.data.middlebury.MiddleburyDataset`, either
    layout); the non-occluded mask is honoured where a scene has one, errors are scaled to
    full resolution and each scene is searched up to its ``ndisp`` at ``resolution`` (from
    ``calib.txt``), or up to ``max_disparity`` where it is given.

    Raises:
        DataError: a bad folder (at the call) or a scene whose ``calib.txt`` has no ``ndisp``
            while ``max_disparity`` is ``None`` (when the pairs are drawn).

    Example:
        >>> import tempfile, numpy as np
        >>> from pathlib import Path
        >>> from kstereo.data.io import write_image, write_pfm
        >>> scene = Path(tempfile.mkdtemp()) / "Toy-perfect"  # a 2014 scene folder, full size
        >>> scene.mkdir()
        >>> for name in ("im0.png", "im1.png"):
        ...     write_image(scene / name, np.random.rand(40, 64).astype(np.float32))
        >>> write_pfm(scene / "disp0.pfm", np.full((40, 64), 12.0, np.float32))
        >>> _ = (scene / "calib.txt").write_text("cam0=[100 0 32; 0 100 20; 0 0 1]\\nwidth=64\\nndisp=30\\n")
        >>> pair = next(middlebury_pairs(scene.parent, "H"))
        >>> tuple(pair["left"].shape), pair["max_disparity"], pair["scale"], float(pair["disparity"].max())
        ((1, 20, 32), 15, 2.0, 6.0)
    """
    from kstereo.data.io import DataError
    from kstereo.data.middlebury import MiddleburyDataset

    dataset = MiddleburyDataset(root, resolution)

    def pairs() -> Iterator[dict]:
        for i in range(len(dataset)):
            item = dataset[i]
            d_max = max_disparity or item["max_disparity"]
            if d_max is None:
                raise DataError(f"{dataset.scenes[i] / 'calib.txt'}: no ndisp; give the search range (--max-disparity)")
            yield {**item, "mask": item.get("nonoccluded"), "max_disparity": d_max}

    return pairs()


def apss_pairs(root: str, split: str = "test", modality: str = "nir") -> Iterator[dict]:
    """Active-Passive SimStereo pairs of ``root/split`` (:class:`~kstereo.data.apstereo.ApStereoDataset`):
    the active NIR frames, or the passive RGB ones with ``modality="rgb"``. Pixels the renderer
    marked occluded (its ``masks/`` folder; the real set has none) are not scored.

    Raises:
        DataError: a missing folder or pair (at the call), a file that cannot be read (when
            the pairs are drawn).

    Example:
        >>> import tempfile
        >>> from kstereo.data.render import RenderConfig, write_split
        >>> root = tempfile.mkdtemp()
        >>> _ = write_split(root, 1, "test", config=RenderConfig(height=24, width=32, supersample=1), progress=False)
        >>> pair = next(apss_pairs(root))
        >>> pair["name"], tuple(pair["left"].shape), pair["scale"], pair["mask"].dtype
        ('scene2000000_0', (1, 24, 32), 1.0, torch.bool)
    """
    from kstereo.data.apstereo import ApStereoDataset

    dataset = ApStereoDataset(root, split, modality)

    def pairs() -> Iterator[dict]:
        for i in range(len(dataset)):
            item = dataset[i]
            mask = ~item["occlusion"] if "occlusion" in item else None
            yield {**item, "mask": mask, "scale": 1.0}

    return pairs()
