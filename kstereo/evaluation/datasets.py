"""Evaluation sets as iterables of pairs: rendered test scenes, Motorcycle, Middlebury 2014.

Each pair is a dict with ``left``, ``right`` (C, H, W), ``disparity`` (1, H, W, ``inf``
where unknown), ``mask`` (pixels to score, or ``None``), ``scale`` (errors are multiplied by
it to report at full resolution) and ``name``.
"""

from __future__ import annotations

from collections.abc import Iterator

__all__ = ["TEST_SEED_OFFSET", "middlebury_pairs", "motorcycle_pairs", "rendered_pairs"]

# seeds of the rendered test split; training uses 0.., validation 1,000,000..
TEST_SEED_OFFSET = 2_000_000


def rendered_pairs(
    count: int, height: int = 480, width: int = 640, seed_offset: int = TEST_SEED_OFFSET
) -> Iterator[dict]:
    """Rendered test scenes from seeds never used in training (training: 0.., validation: 1e6..).

    Smaller frames scale the focal length and the disparity range with the width, so the
    scenes look the same at any size.

    Example:
        >>> pair = next(rendered_pairs(1, height=24, width=32))
        >>> pair["name"], tuple(pair["left"].shape), pair["scale"]
        ('rendered_2000000', (1, 24, 32), 1.0)
    """
    from kstereo.data.render import RenderConfig, render_scene

    base = RenderConfig()
    scale = width / base.width
    cfg = RenderConfig(
        height=height,
        width=width,
        focal=base.focal * scale,
        min_disparity=base.min_disparity * scale,
        max_disparity=base.max_disparity * scale,
    )
    for i in range(count):
        out = render_scene(seed_offset + i, cfg)
        yield {
            "name": f"rendered_{seed_offset + i}",
            "left": out["left"],
            "right": out["right"],
            "disparity": out["disparity"],
            "mask": None,
            "scale": 1.0,
        }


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
