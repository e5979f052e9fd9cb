"""Evaluation sets as iterables of pairs: rendered test scenes, Motorcycle, Middlebury 2014.

Each pair is a dict with ``left``, ``right`` (C, H, W), ``disparity`` (1, H, W, ``inf``
where unknown), ``mask`` (pixels to score, or ``None``), ``scale`` (errors are multiplied by
it to report at full resolution) and ``name``.
"""

from __future__ import annotations

from collections.abc import Iterator

__all__ = ["middlebury_pairs", "motorcycle_pairs", "rendered_pairs"]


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


def middlebury_pairs(root: str, resolution: str = "Q") -> Iterator[dict]:
    """Middlebury 2014 scenes; the non-occluded mask is honoured, errors scaled to full resolution."""
    from kstereo.data.middlebury import MiddleburyDataset

    dataset = MiddleburyDataset(root, resolution)
    for i in range(len(dataset)):
        item = dataset[i]
        yield {**item, "mask": item.get("nonoccluded")}
