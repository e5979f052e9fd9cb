"""Matcher outputs cached per image: what the refiner trains on."""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn
from torch.utils.data import Dataset

from kstereo.core.checks import check_finite_number
from kstereo.core.files import atomic_write
from kstereo.matching import HierarchicalZNCCMatcher
from kstereo.matching.cues import CUE_NAMES, cue_map
from kstereo.matching.verification import full_search_margin, verification_range

__all__ = ["MatchedCache", "RandomCrops", "as_float", "match_item"]

log = logging.getLogger(__name__)


def match_item(item: dict, matcher: HierarchicalZNCCMatcher, cues: bool = False, screens: bool = False) -> dict:
    """Run the matcher on one dataset item; keep what training and evaluation need (with
    ``cues``, also the confidence cues of :meth:`~HierarchicalZNCCMatcher.match_with_cues`;
    with ``screens``, the maps the semi-dense selection reads, in float32 as the pipeline has
    them: ``peak_margin`` and ``full_search_margin``, :mod:`kstereo.inference.selection`)."""
    left, right = item["left"][None], item["right"][None]
    if cues or screens:
        result, cue_maps = matcher.match_with_cues(left, right)
    else:
        result, cue_maps = matcher(left, right), None
    gt = item["disparity"]
    valid = torch.isfinite(gt)
    out = {
        "name": item["name"],
        "d_raw": result.disparity[0].to(torch.int16),
        "cost_volume": result.cost_volume[0].to(torch.float16),
        "support": result.support[0].bool(),
        "disparity": gt,
        "valid": valid,
    }
    if cues:
        out["cues"] = cue_maps[0].to(torch.float16)
    if screens:
        d_check = verification_range(matcher.max_disparity, left.shape[-1])  # as the pipeline: past the range
        out["peak_margin"] = cue_map(cue_maps, "peak_margin")[0].float()
        out["full_search_margin"] = full_search_margin(left, right, result.disparity, d_check, matcher.window)[0]
    for mask in ("occlusion", "shadow"):
        if mask in item:
            out[mask] = item[mask]
    return out


class MatchedCache(Dataset):
    """Runs the matcher once per image of ``dataset`` and stores the result under ``cache_dir``.

    The cache key holds the matcher settings, the cues and the jitter, so changing them never
    reuses stale files. Items are dicts of ``d_raw`` (1,H,W), ``cost_volume``/``support``
    (2r+1,H,W), ``disparity`` (1,H,W, inf where unknown), ``valid`` (1,H,W), the record's
    ``index`` and, with ``cues``, ``cues`` (6,H,W); with ``screens``, ``peak_margin`` and
    ``full_search_margin`` (1,H,W), what the semi-dense selection reads (validation).

    Args:
        dataset: items with ``left``, ``right``, ``disparity`` and ``name``.
        matcher: the matcher whose outputs are cached.
        cache_dir: where the records go (one folder per key).
        progress: show a progress bar while matching.
        cues: also store the confidence cues (:meth:`HierarchicalZNCCMatcher.match_with_cues`).
        screens: also store the selection's maps (:func:`match_item`).
        variants: records per image: the image as it is, then ``variants - 1`` copies jittered
            by ``augment`` before matching, each from its own seed.
        augment: a :class:`~kstereo.data.augment.PhotometricJitter` (needed for ``variants > 1``).

    Example:
        >>> import tempfile
        >>> from kstereo.data.render import RenderConfig, write_split
        >>> from kstereo.data.apstereo import ApStereoDataset
        >>> from kstereo.data.augment import PhotometricJitter
        >>> root = tempfile.mkdtemp()
        >>> tiny = RenderConfig(height=32, width=48, min_disparity=2, max_disparity=8, supersample=1)
        >>> _ = write_split(root, 2, "validation", config=tiny, progress=False)
        >>> matcher = HierarchicalZNCCMatcher(12, levels=2)
        >>> cache = MatchedCache(ApStereoDataset(root, "validation"), matcher, root + "/cache", progress=False)
        >>> len(cache), cache[0]["cost_volume"].shape, cache[1]["index"]
        (2, torch.Size([7, 32, 48]), 1)
        >>> crops = RandomCrops(cache, crop=16, samples=5)
        >>> len(crops), crops[3]["d_raw"].shape
        (5, torch.Size([1, 16, 16]))
        >>> jittered = MatchedCache(ApStereoDataset(root, "validation"), matcher, root + "/cache", progress=False,
        ...                         cues=True, variants=2, augment=PhotometricJitter())
        >>> len(jittered), jittered[1]["cues"].shape
        (4, torch.Size([6, 32, 48]))
    """

    def __init__(
        self,
        dataset: Dataset,
        matcher: HierarchicalZNCCMatcher,
        cache_dir: str | Path,
        progress: bool = True,
        cues: bool = False,
        variants: int = 1,
        augment: nn.Module | None = None,
        screens: bool = False,
    ) -> None:
        check_finite_number(variants, "variants", minimum=1, integer=True)
        if variants > 1 and augment is None:
            raise ValueError(f"variants={variants} needs an augment module (e.g. PhotometricJitter()) to jitter with")
        self.dataset, self.matcher, self.cues, self.augment, self.screens = dataset, matcher, cues, augment, screens
        key = f"d{matcher.max_disparity}_w{matcher.window}_l{matcher.levels}_r{matcher.radius}"
        if cues:  # the cue count names the folder: a new cue re-matches instead of reading 4 channels
            key += f"_cues{len(CUE_NAMES)}"
        if screens:
            key += "_screens"
        if variants > 1:  # the jitter's settings name the folder: other settings, other records
            key += "_aug" + hashlib.sha1(repr(augment).encode()).hexdigest()[:8]
        self.cache_dir = Path(cache_dir) / key
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        names = [entry[0] for entry in getattr(dataset, "items", [])] or [str(i) for i in range(len(dataset))]
        self.sources = [(i, k) for i in range(len(names)) for k in range(variants)]
        self.paths = [
            self.cache_dir / (f"{names[i]}.pt" if k == 0 else f"{names[i]}_jitter{k}.pt") for i, k in self.sources
        ]
        missing = [j for j, p in enumerate(self.paths) if not p.is_file()]
        if missing:
            log.info("matching %d images into %s", len(missing), self.cache_dir)
            iterator = missing
            if progress:
                from tqdm import tqdm

                iterator = tqdm(missing, desc="matching", unit="image", disable=None)  # off when not on a terminal
            for j in iterator:
                with atomic_write(self.paths[j]) as tmp:  # a killed run never leaves half a file
                    torch.save(self._match(*self.sources[j]), tmp)

    @torch.no_grad()
    def _match(self, index: int, variant: int) -> dict:
        item = self.dataset[index]
        if variant:
            left, right = self.augment(item["left"][None], item["right"][None], seed=1_000 * index + variant)
            item = {**item, "left": left[0], "right": right[0]}
        return match_item(item, self.matcher, self.cues, self.screens)

    def __len__(self) -> int:
        return len(self.paths)

    def record(self, index: int) -> dict:
        """The stored record, compact dtypes (int16, float16, bool)."""
        return torch.load(self.paths[index], weights_only=True)

    def __getitem__(self, index: int) -> dict:
        # the index lets validation count each record once under a padding distributed sampler
        return {**as_float(self.record(index)), "index": index}


def as_float(record: dict) -> dict:
    """Model-ready tensors from a compact record (non-tensor entries dropped)."""
    out = {k: v for k, v in record.items() if torch.is_tensor(v)}
    for key in ("d_raw", "cost_volume", "support", "cues"):
        if key in out:
            out[key] = out[key].float()
    return out


def draw_crop(seed: int, epoch: int, index: int, items: list[dict], key: str, crop: int):
    """``(generator, item, y, x)``: crop ``index`` of ``epoch``, the same draw for the same
    arguments (an item of ``items``, then the corner of a ``crop`` square inside its ``key``)."""
    g = torch.Generator().manual_seed(seed + 1_000_003 * epoch + index)
    item = items[int(torch.randint(len(items), (1,), generator=g))]
    h, w = item[key].shape[-2:]
    y = int(torch.randint(h - crop + 1, (1,), generator=g))
    x = int(torch.randint(w - crop + 1, (1,), generator=g))
    return g, item, y, x


class RandomCrops(Dataset):
    """``samples`` random ``crop x crop`` windows drawn from a :class:`MatchedCache` (or from the
    records of several, alike: e.g. a scene's grey and colour frames), in RAM.

    Geometry is untouched (no flips, no rescaling): the truncated volume is tied to the
    rectified pair. ZNCC is invariant to gain and bias, so photometric changes of that kind
    would leave the inputs unchanged; the renderer's noise model varies per scene instead.
    """

    def __init__(self, cache: MatchedCache | Sequence[MatchedCache], crop: int, samples: int, seed: int = 0) -> None:
        caches = [cache] if isinstance(cache, MatchedCache) else list(cache)
        self.records = [c.record(i) for c in caches for i in range(len(c))]  # compact dtypes in RAM
        if not self.records:
            raise ValueError("no cached records to crop from")
        self.crop, self.samples, self.seed = crop, samples, seed
        self.epoch = 0
        h = min(r["d_raw"].shape[-2] for r in self.records)
        w = min(r["d_raw"].shape[-1] for r in self.records)
        if crop > h or crop > w:
            raise ValueError(f"crop {crop} is larger than the cached images ({h}x{w})")

    def __len__(self) -> int:
        return self.samples

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __getitem__(self, index: int) -> dict:
        _, record, y, x = draw_crop(self.seed, self.epoch, index, self.records, "d_raw", self.crop)
        return as_float(
            {k: v[..., y : y + self.crop, x : x + self.crop] for k, v in record.items() if torch.is_tensor(v)}
        )
