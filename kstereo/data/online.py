"""Training crops matched on the fly from freshly jittered pairs (``data.jitter: online``).

:class:`~kstereo.data.cache.MatchedCache` matches each scene once as rendered and
``variants - 1`` times after a :class:`~kstereo.data.augment.PhotometricJitter`: a fixed set of
jitters. Here every crop draws its own: the strip of the pair that the crop's matches can reach
(its rows and columns, the search range to the left, a margin for the pyramid's windows) is
jittered and matched again, a few ms in the numba kernel. The same share of crops is jittered
as with the cache, ``(variants - 1) / variants``.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.utils.data import Dataset

from kstereo.data.cache import as_float, draw_crop, match_item
from kstereo.matching import HierarchicalZNCCMatcher

__all__ = ["OnlineJitterCrops"]


class OnlineJitterCrops(Dataset):
    """``samples`` random ``crop x crop`` training records, each matched from a strip of its pair.

    Args:
        dataset: items with ``left``, ``right`` (C, H, W), ``disparity`` (1, H, W) and optional
            ``occlusion`` / ``shadow`` masks (e.g. :class:`~kstereo.data.apstereo.ApStereoDataset`).
        matcher: the matcher whose outputs the refiner trains on.
        augment: the jitter (:class:`~kstereo.data.augment.PhotometricJitter`).
        crop: side of the crops.
        samples: crops per epoch.
        jitter_share: share of crops that are jittered before matching.
        cues: also give the confidence cues.
        seed: seed of the draws (scene, position, jitter).

    Example:
        >>> from kstereo.data.augment import PhotometricJitter
        >>> from kstereo.data.render import RenderConfig, render_scene
        >>> scene = render_scene(3, RenderConfig(height=48, width=96, max_disparity=20))
        >>> crops = OnlineJitterCrops([{**scene, "name": "s"}], HierarchicalZNCCMatcher(24, levels=2),
        ...                           PhotometricJitter(), crop=32, samples=4, cues=True)
        >>> record = crops[0]
        >>> record["cost_volume"].shape, record["cues"].shape
        (torch.Size([7, 32, 32]), torch.Size([6, 32, 32]))
    """

    def __init__(
        self,
        dataset,
        matcher: HierarchicalZNCCMatcher,
        augment: nn.Module,
        crop: int,
        samples: int,
        jitter_share: float = 0.5,
        cues: bool = False,
        seed: int = 0,
    ) -> None:
        if not 0.0 <= jitter_share <= 1.0:
            raise ValueError(f"jitter_share must be in [0, 1], got {jitter_share}")
        self.items = [dataset[i] for i in range(len(dataset))]  # the rendered frames, in RAM
        if not self.items:
            raise ValueError("the dataset has no items to crop from")
        h, w = self.items[0]["left"].shape[-2:]
        if crop > h or crop > w:
            raise ValueError(f"crop {crop} is larger than the images ({h}x{w})")
        self.matcher, self.augment, self.crop, self.samples = matcher, augment, crop, samples
        self.jitter_share, self.cues, self.seed = jitter_share, cues, seed
        # the coarsest level's window, at full resolution, reaches this far past the crop
        self.margin = (matcher.window // 2 + 1) * 2 ** (matcher.levels - 1)
        self.epoch = 0

    def __len__(self) -> int:
        return self.samples

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _strip(self, h: int, w: int, y: int, x: int) -> tuple[slice, slice]:
        """Rows and columns the crop's matches depend on, aligned to the pyramid's cells."""
        cell = 2 ** (self.matcher.levels - 1)
        y0 = max(0, (y - self.margin) // cell * cell)
        x0 = max(0, (x - self.matcher.max_disparity - self.margin) // cell * cell)
        y1 = min(h, y + self.crop + self.margin)
        x1 = min(w, max(x + self.crop + self.margin, x0 + self.matcher.max_disparity + 1))  # the matcher's minimum
        return slice(y0, y1), slice(x0, x1)

    @torch.no_grad()
    def __getitem__(self, index: int) -> dict:
        g, item, y, x = draw_crop(self.seed, self.epoch, index, self.items, "left", self.crop)
        rows, cols = self._strip(*item["left"].shape[-2:], y, x)
        strip = {k: v[..., rows, cols] for k, v in item.items() if torch.is_tensor(v)}
        if float(torch.rand((), generator=g)) < self.jitter_share:
            seed = int(torch.randint(2**31 - 1, (1,), generator=g))
            with torch.random.fork_rng(devices=[]):  # the jitter seeds the global generator: keep training's
                left, right = self.augment(strip["left"][None], strip["right"][None], seed=seed)
            strip = {**strip, "left": left[0], "right": right[0]}
        record = match_item({**strip, "name": ""}, self.matcher, self.cues)
        top, left = y - rows.start, x - cols.start
        window = (slice(top, top + self.crop), slice(left, left + self.crop))
        return as_float({k: v[..., window[0], window[1]] for k, v in record.items() if torch.is_tensor(v)})
