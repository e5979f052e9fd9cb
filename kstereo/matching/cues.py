"""Domain-free confidence cues: what the truncated volume cannot show the refiner.

The refiner sees the ZNCC volume only at ``d_raw +- r`` and never the image. Six cheap
per-pixel channels fill that gap, each invariant to the gain and offset of the images, so
they mean the same on any sensor:

- ``texture``: log standard deviation of the left window, relative to the frame's median
  (textureless and dark surfaces, where noise decides the match);
- ``intensity``: the left image normalised by its window mean and standard deviation, so the
  refiner sees image edges (window fattening at depth discontinuities starts there);
- ``peak_margin``: best minus second-best ZNCC peak of the full search at the coarsest level
  (repetitive textures and ambiguous matches, beyond the +- r band);
- ``uniqueness``: how much nearer another left pixel is that claims the same right pixel
  (occlusions and the wrong matches that violate the uniqueness constraint), a left-right
  check from the left map alone, without matching the right view;
- ``lookalike_behind`` and ``lookalike_ahead``: the share of the pixel's look-alike
  neighbours (similar intensity, up to 6 px away) whose raw disparity lies more than about
  1 px behind or ahead of its own. Window fattening at a depth edge gives a background pixel
  the foreground's disparity; its look-alikes are the rest of the background, behind it.
  Neither a left-right check nor the ZNCC peak sees this: the fattened match is consistent
  in both views and strong (:func:`~kstereo.matching.lookalike.lookalike_disagreement`).

The channels come in a fixed order and new ones are only appended, so a refiner trained on
the first ``K`` cues keeps working (:class:`~kstereo.models.BayesianRefiner` reads the first
``cue_channels``).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from kstereo.core.box import box_mean, replicate_interior
from kstereo.core.checks import check_finite_number, check_odd, check_shape
from kstereo.matching.lookalike import frame_median, lookalike_disagreement
from kstereo.matching.zncc import DEFAULT_EPS, center_images, check_pair_and_disparity, zncc_volume_unchecked

__all__ = [
    "CUE_NAMES",
    "ConfidenceCues",
    "confidence_cues",
    "cue_channels",
    "cue_map",
    "peak_margin",
    "refresh_cues",
    "window_moments",
]

#: The cue channels, in order.
CUE_NAMES = ("texture", "intensity", "peak_margin", "uniqueness", "lookalike_behind", "lookalike_ahead")


def window_moments(image: torch.Tensor, window: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and standard deviation of each full ``window x window`` neighbourhood over all
    channels; pixels closer than ``window // 2`` to the border take their nearest full window's.

    Shape:
        - Input: :math:`(B, C, H, W)`
        - Output: two :math:`(B, 1, H, W)`

    Example:
        >>> mean, std = window_moments(torch.arange(25.0).view(1, 1, 5, 5), 3)
        >>> mean[0, 0, 2].tolist(), round(float(std[0, 0, 0, 0]), 3)
        ([11.0, 11.0, 12.0, 13.0, 13.0], 4.163)
    """
    half = window // 2
    mean = box_mean(image.mean(1, keepdim=True), window)
    square = box_mean((image * image).mean(1, keepdim=True), window)
    var = (square - mean * mean).clamp_min(0.0)
    return replicate_interior(mean, half), replicate_interior(var, half).sqrt()


def peak_margin(volume: torch.Tensor) -> torch.Tensor:
    """Best score minus the best one more than 1 px from it, per pixel of a full volume.

    Shape:
        - Input: :math:`(B, D, H, W)`, ``-inf`` for candidates that were not searched
        - Output: :math:`(B, 1, H, W)` in [0, 2]

    Example:
        >>> round(float(peak_margin(torch.tensor([0.9, 0.8, 0.1, 0.5]).view(1, 4, 1, 1))), 4)  # 0.8 is the peak's flank
        0.4
    """
    best, index = volume.max(1, keepdim=True)
    ds = torch.arange(volume.shape[1], device=volume.device).view(1, -1, 1, 1)
    rivals = torch.where((ds - index).abs() <= 1, torch.full_like(volume, -math.inf), volume)
    margin = (best - rivals.max(1, keepdim=True).values).clamp(0.0, 2.0)
    return torch.where(torch.isfinite(best), margin, torch.zeros_like(margin))


def upsample_ancestor(coarse: torch.Tensor, height: int, width: int, factor: int) -> torch.Tensor:
    """Each full-resolution pixel's ancestor value, ``factor`` times coarser (nearest upsampling).

    Pixel ``(y, x)`` takes ``coarse[..., y // factor, x // factor]``, clamped to the last row and
    column, as the matcher's chain of 2x upsamplings does (the pyramid floors odd sizes, so
    ``factor`` cannot be read off the shapes).

    Args:
        coarse: the coarse map, :math:`(*, h, w)`.
        height, width: the full-resolution size.
        factor: how many times coarser ``coarse`` is, e.g. ``2 ** (levels - 1)``.

    Returns:
        :math:`(*, H, W)`, a new tensor of ``coarse``'s dtype.

    Example:
        >>> upsample_ancestor(torch.tensor([[1, 2], [3, 4]]), 3, 5, 2).tolist()
        [[1, 1, 2, 2, 2], [1, 1, 2, 2, 2], [3, 3, 4, 4, 4]]
    """
    rows = (torch.arange(height, device=coarse.device) // factor).clamp(max=coarse.shape[-2] - 1)
    cols = (torch.arange(width, device=coarse.device) // factor).clamp(max=coarse.shape[-1] - 1)
    return coarse[..., rows[:, None], cols[None, :]]


def _uniqueness(disparity: torch.Tensor, radius: int) -> torch.Tensor:
    """``max d`` of the left pixels that land on the same right pixel, minus this pixel's ``d``."""
    width = disparity.shape[-1]
    target = (torch.arange(width, device=disparity.device).view(1, 1, 1, -1) - disparity.long()).clamp(0, width - 1)
    claimed = torch.full_like(disparity, -math.inf).scatter_reduce(3, target, disparity, "amax")
    return (torch.gather(claimed, 3, target) - disparity).clamp(0, 4 * radius) / radius


def cue_channels(
    grey: torch.Tensor,
    mean: torch.Tensor,
    std: torch.Tensor,
    margin: torch.Tensor,
    disparity: torch.Tensor,
    radius: int,
    levels: int,
) -> torch.Tensor:
    """The :data:`CUE_NAMES` channels from what the matcher computed anyway.

    Args:
        grey: the centred left image's channel mean, :math:`(B, 1, H, W)`.
        mean, std: its window moments (:func:`window_moments`).
        margin: :func:`peak_margin` of the coarsest level's full search, :math:`(B, 1, h, w)`.
        disparity: the integer raw disparity, :math:`(B, 1, H, W)`.
        radius: the matcher's radius (scales the uniqueness cue).
        levels: the matcher's pyramid levels (``margin`` is ``2 ** (levels - 1)`` times coarser).

    Returns:
        :math:`(B, 6, H, W)`, each channel of order 1.
    """
    height, width = disparity.shape[-2:]
    scale = frame_median(std).clamp_min(1e-12)
    log_std = torch.log(std + 1e-3 * scale)
    texture = ((log_std - frame_median(log_std)) / 2).clamp(-2, 2)
    intensity = ((grey - mean) / (std + 0.1 * scale)).clamp(-3, 3) / 3
    up = upsample_ancestor(margin, height, width, 2 ** (levels - 1))
    lookalikes = lookalike_disagreement(grey, std, disparity)
    return torch.cat([texture, intensity, up, _uniqueness(disparity, radius), lookalikes], 1).to(disparity.dtype)


def cue_map(cues: torch.Tensor, name: str) -> torch.Tensor:
    """The channel ``name`` of a :data:`CUE_NAMES` stack, kept 4-D.

    Shape:
        - cues: :math:`(B, K, H, W)` with the first ``K`` of :data:`CUE_NAMES`
        - Output: :math:`(B, 1, H, W)`, a view

    Example:
        >>> cues = torch.arange(6.0).view(1, 6, 1, 1).expand(2, 6, 3, 4)
        >>> cue_map(cues, "peak_margin").shape, float(cue_map(cues, "peak_margin")[0, 0, 0, 0])
        (torch.Size([2, 1, 3, 4]), 2.0)
    """
    if name not in CUE_NAMES:
        raise ValueError(f"unknown cue {name!r}; known: {', '.join(CUE_NAMES)}")
    check_shape(cues, "cues", ["B", "K", "H", "W"])
    index = CUE_NAMES.index(name)
    if index >= cues.shape[1]:
        raise ValueError(f"cues of shape {tuple(cues.shape)} hold no {name!r} channel (it is channel {index})")
    return cues[:, index : index + 1]


def refresh_cues(
    cues: torch.Tensor, left: torch.Tensor, disparity: torch.Tensor, window: int, radius: int
) -> torch.Tensor:
    """``cues`` with the channels that read the raw disparity (uniqueness, look-alikes)
    recomputed for a new ``disparity``; the others describe the images and stay.

    Shape:
        - cues: :math:`(B, 6, H, W)`; left: :math:`(B, C, H, W)`; disparity :math:`(B, 1, H, W)`
        - Output: :math:`(B, 6, H, W)`, a new tensor

    Example:
        >>> left = torch.rand(1, 1, 16, 24)
        >>> d = torch.full((1, 1, 16, 24), 3.0)
        >>> cues = confidence_cues(left, torch.roll(left, -3, dims=-1), d, 8, levels=1)
        >>> torch.allclose(refresh_cues(cues, left, d, 7, 3), cues)
        True
    """
    check_shape(cues, "cues", ["B", str(len(CUE_NAMES)), "H", "W"])
    grey_left = center_images(left)
    std = window_moments(grey_left, window)[1]
    out = cues.clone()
    first = CUE_NAMES.index("uniqueness")
    out[:, first : first + 1] = _uniqueness(disparity, radius).to(cues.dtype)
    out[:, first + 1 :] = lookalike_disagreement(grey_left.mean(1, keepdim=True), std, disparity).to(cues.dtype)
    return out


def confidence_cues(
    left: torch.Tensor,
    right: torch.Tensor,
    disparity: torch.Tensor,
    max_disparity: int,
    window: int = 7,
    levels: int = 3,
    radius: int = 3,
) -> torch.Tensor:
    """The :data:`CUE_NAMES` channels of a matched pair, computed from scratch in PyTorch.

    :meth:`HierarchicalZNCCMatcher.match_with_cues
    <kstereo.matching.HierarchicalZNCCMatcher.match_with_cues>` gives the same channels at
    almost no cost, from statistics the matcher computes anyway; use this function for a
    disparity that came from elsewhere.

    Args:
        left, right: the rectified pair, as given to the matcher.
        disparity: the integer raw disparity.
        max_disparity, window, levels, radius: the matcher's settings.

    Shape:
        - left, right: :math:`(B, C, H, W)`; disparity :math:`(B, 1, H, W)`
        - Output: :math:`(B, 6, H, W)`

    Example:
        >>> left = torch.rand(1, 1, 32, 48)
        >>> right = torch.roll(left, -4, dims=-1)
        >>> d = torch.full((1, 1, 32, 48), 4.0)
        >>> cues = confidence_cues(left, right, d, 12, levels=2)
        >>> cues.shape, bool(torch.isfinite(cues).all())
        (torch.Size([1, 6, 32, 48]), True)
        >>> torch.allclose(cues, confidence_cues(3 * left + 1, 3 * right + 1, d, 12, levels=2), atol=1e-4)
        True
    """
    check_pair_and_disparity(left, right, disparity)
    left, right = center_images(left), center_images(right)
    mean, std = window_moments(left, window)
    coarse_l, coarse_r = left, right
    for _ in range(levels - 1):
        coarse_l, coarse_r = F.avg_pool2d(coarse_l, 2), F.avg_pool2d(coarse_r, 2)
    d_max = math.ceil(max_disparity / 2 ** (levels - 1))
    volume, _ = zncc_volume_unchecked(coarse_l, coarse_r, d_max, window, DEFAULT_EPS)
    return cue_channels(left.mean(1, keepdim=True), mean, std, peak_margin(volume), disparity, radius, levels)


class ConfidenceCues(nn.Module):
    """Module form of :func:`confidence_cues` with the matcher's settings.

    Args:
        max_disparity, window, levels, radius: as the :class:`~kstereo.matching.HierarchicalZNCCMatcher`.

    Shape:
        - left, right: :math:`(B, C, H, W)`; disparity :math:`(B, 1, H, W)`
        - Output: :math:`(B, 6, H, W)`

    Example:
        >>> cues = ConfidenceCues(12, levels=2)
        >>> left = torch.rand(2, 1, 16, 32)
        >>> cues(left, left, torch.zeros(2, 1, 16, 32)).shape
        torch.Size([2, 6, 16, 32])
    """

    channels = len(CUE_NAMES)

    def __init__(self, max_disparity: int, window: int = 7, levels: int = 3, radius: int = 3) -> None:
        super().__init__()
        check_finite_number(max_disparity, "max_disparity", minimum=1, integer=True)
        check_odd(window, "window")
        check_finite_number(levels, "levels", minimum=1, integer=True)
        check_finite_number(radius, "radius", minimum=1, integer=True)
        self.max_disparity, self.window, self.levels, self.radius = max_disparity, window, levels, radius

    @classmethod
    def like(cls, matcher: nn.Module) -> ConfidenceCues:
        """The cues of a :class:`~kstereo.matching.HierarchicalZNCCMatcher`'s settings."""
        return cls(matcher.max_disparity, matcher.window, matcher.levels, matcher.radius)

    def forward(self, left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
        return confidence_cues(left, right, disparity, self.max_disparity, self.window, self.levels, self.radius)

    def extra_repr(self) -> str:
        return f"max_disparity={self.max_disparity}, window={self.window}, levels={self.levels}, radius={self.radius}"
