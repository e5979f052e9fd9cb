"""Coarse-to-fine ZNCC block matching: the raw disparity and truncated cost volume."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from kstereo.core.box import replicate_interior
from kstereo.core.checks import check_finite_number, check_odd
from kstereo.layers.truncate import cost_volume_truncate
from kstereo.matching._backend import compiled_kernels_apply, numba_available
from kstereo.matching.cues import cue_channels, peak_margin, upsample_ancestor, window_moments
from kstereo.matching.zncc import (
    DEFAULT_EPS,
    center_images,
    check_stereo_pair,
    check_zncc_settings,
    zncc_volume_unchecked,
)

__all__ = ["HierarchicalZNCCMatcher", "MatchResult", "numba_available"]


class MatchResult(NamedTuple):
    """Output of :class:`HierarchicalZNCCMatcher`.

    ``disparity``: integer-valued raw disparity :math:`d_{raw}`, float, :math:`(B, 1, H, W)`;
    ``cost_volume``: truncated ZNCC volume :math:`V^t` at ``d_raw + k``, :math:`(B, 2r+1, H, W)`;
    ``support``: :math:`\\chi`, 1 where ``d_raw + k`` lies in ``[0, max_disparity]``.
    """

    disparity: torch.Tensor
    cost_volume: torch.Tensor
    support: torch.Tensor


def _half_size(image: torch.Tensor) -> torch.Tensor:
    """The 2x2 average (a last odd row or column dropped): ``F.avg_pool2d(image, 2)``'s numbers
    in float32 and float64, in a quarter of its time on a CPU."""
    if image.dtype not in (torch.float32, torch.float64):  # low precision: avg_pool2d's wider sums
        return F.avg_pool2d(image, 2)
    even = image[..., : image.shape[-2] // 2 * 2, : image.shape[-1] // 2 * 2]
    top, bottom = even[..., 0::2, :], even[..., 1::2, :]
    return (top[..., 0::2] + top[..., 1::2] + bottom[..., 0::2] + bottom[..., 1::2]) / 4


def _pyramid(image: torch.Tensor, levels: int) -> list[torch.Tensor]:
    out = [image]
    for _ in range(levels - 1):
        out.append(_half_size(out[-1]))
    return out


class HierarchicalZNCCMatcher(nn.Module):
    r"""Coarse-to-fine ZNCC matcher (Faugeras et al.) giving the refiner's inputs.

    The pair is halved ``levels - 1`` times (2x2 average). The coarsest level is searched
    over its whole range ``0..ceil(max_disparity / 2^(levels-1))``; each finer level
    doubles the parent's disparity and searches ``+- radius`` around it with exact
    windows. At full resolution the ZNCC at ``d_raw + k``, ``k = -radius..radius``, forms the
    truncated volume :math:`V^t` and its support :math:`\chi` (eqs. 1-2 of the paper).

    Two back ends compute the same numbers: a compiled numba kernel that evaluates only the
    candidates (CPU, the fast path, chosen by ``backend="auto"`` for CPU tensors that need no
    gradient) and a PyTorch path built on :func:`~kstereo.matching.zncc.zncc_cost_volume`
    (any device, differentiable in the volume).

    Args:
        max_disparity: largest disparity searched (inclusive), below the image width.
        window: odd side of the correlation window.
        levels: pyramid levels (1 means a full search at full resolution).
        radius: search half-width at the finer levels and half-width of :math:`V^t`.
        eps: textureless floor on the product of window variances.
        backend: ``"auto"``, ``"numba"`` or ``"torch"``.

    Shape:
        - Input: left, right :math:`(B, C, H, W)`
        - Output: :class:`MatchResult` with :math:`(B, 1, H, W)` and two :math:`(B, 2r+1, H, W)`

    Example:
        >>> left = torch.rand(1, 1, 32, 48)
        >>> right = torch.roll(left, -6, dims=-1)
        >>> matcher = HierarchicalZNCCMatcher(max_disparity=16, window=5, levels=2, radius=2)
        >>> result = matcher(left, right)
        >>> result.disparity.shape, result.cost_volume.shape
        (torch.Size([1, 1, 32, 48]), torch.Size([1, 5, 32, 48]))
        >>> float(result.disparity[0, 0, 16, 30])
        6.0
    """

    def __init__(
        self,
        max_disparity: int = 160,
        window: int = 7,
        levels: int = 3,
        radius: int = 3,
        eps: float = DEFAULT_EPS,
        backend: str = "auto",
    ) -> None:
        super().__init__()
        check_finite_number(max_disparity, "max_disparity", minimum=1, integer=True)
        check_odd(window, "window")
        check_finite_number(levels, "levels", minimum=1, integer=True)
        check_finite_number(radius, "radius", minimum=1, integer=True)
        check_finite_number(eps, "eps", minimum=0.0, strict=True)
        if backend not in ("auto", "numba", "torch"):
            raise ValueError(f"backend must be 'auto', 'numba' or 'torch', got {backend!r}")
        if backend == "numba" and not numba_available():
            raise ImportError("backend='numba' needs numba: pip install numba")
        self.max_disparity = max_disparity
        self.window = window
        self.levels = levels
        self.radius = radius
        self.eps = eps
        self.backend = backend

    def extra_repr(self) -> str:
        return (
            f"max_disparity={self.max_disparity}, window={self.window}, levels={self.levels}, "
            f"radius={self.radius}, backend={self.backend!r}"
        )

    def _level_max(self, level: int) -> int:
        return math.ceil(self.max_disparity / 2**level)

    def _use_numba(self, left: torch.Tensor, right: torch.Tensor) -> bool:
        if self.backend != "auto":
            return self.backend == "numba"
        return compiled_kernels_apply(left, right)

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> MatchResult:
        return self._match(left, right)[0]

    def match_with_cues(self, left: torch.Tensor, right: torch.Tensor) -> tuple[MatchResult, torch.Tensor]:
        """The match and its confidence cues (:mod:`kstereo.matching.cues`), from statistics
        the search computes anyway: the left window moments and the coarsest level's peak margin.

        Shape:
            - Output: :class:`MatchResult` and cues :math:`(B, 6, H, W)`

        Example:
            >>> matcher = HierarchicalZNCCMatcher(16, levels=2)
            >>> left = torch.rand(1, 1, 32, 48)
            >>> match, cues = matcher.match_with_cues(left, torch.roll(left, -4, dims=-1))
            >>> cues.shape
            torch.Size([1, 6, 32, 48])
        """
        match, (grey, mean, std, margin) = self.match_with_statistics(left, right)
        return match, cue_channels(grey, mean, std, margin, match.disparity, self.radius, self.levels)

    def match_with_statistics(self, left: torch.Tensor, right: torch.Tensor) -> tuple[MatchResult, tuple]:
        """The match and the statistics the cues are built from, before they are: the centred
        left grey image, its window mean and standard deviation, and the coarsest level's peak
        margin (:func:`~kstereo.matching.cues.cue_channels` turns them into the cues).

        Shape:
            - Output: :class:`MatchResult` and ``(grey, mean, std)`` :math:`(B, 1, H, W)` each, the
              margin :math:`(B, 1, h, w)` at the coarsest level

        Example:
            >>> matcher = HierarchicalZNCCMatcher(16, levels=2)
            >>> left = torch.rand(1, 1, 32, 48)
            >>> match, (grey, mean, std, margin) = matcher.match_with_statistics(left, torch.roll(left, -4, -1))
            >>> grey.shape, margin.shape
            (torch.Size([1, 1, 32, 48]), torch.Size([1, 1, 16, 24]))
        """
        return self._match(left, right, cues=True)

    def _match(self, left: torch.Tensor, right: torch.Tensor, cues: bool = False):
        """``(MatchResult, extras)``; extras (with ``cues``): the centred left grey image, its
        window moments and the coarsest level's peak margin, else ``None``."""
        check_stereo_pair(left, right)
        check_zncc_settings(self.max_disparity, self.window, left.shape[-1])
        smallest = min(left.shape[-2:]) // 2 ** (self.levels - 1)
        if smallest < 1:
            raise ValueError(
                f"levels={self.levels} halves the {tuple(left.shape[-2:])} image below one pixel; use fewer levels"
            )
        pyr_l = _pyramid(center_images(left), self.levels)
        pyr_r = _pyramid(center_images(right), self.levels)
        if self._use_numba(left, right):
            match, margin, moments = self._forward_numba(pyr_l, pyr_r, cues)
        else:
            match, margin = self._forward_torch(pyr_l, pyr_r)
            moments = window_moments(pyr_l[0], self.window) if cues else None
        if not cues:
            return match, None
        return match, (pyr_l[0].mean(1, keepdim=True), *moments, margin.to(pyr_l[0].dtype))

    # -- PyTorch path: full volume per level, band search by gathering -------------------
    def _forward_torch(self, pyr_l: list[torch.Tensor], pyr_r: list[torch.Tensor]) -> tuple[MatchResult, torch.Tensor]:
        best = None
        volume = None
        margin = None
        for level in reversed(range(self.levels)):
            left, right = pyr_l[level], pyr_r[level]
            d_max = self._level_max(level)
            volume, _ = zncc_volume_unchecked(left, right, d_max, self.window, self.eps)
            if best is None:
                center = torch.full_like(left[:, :1], d_max // 2, dtype=torch.long)
                radius = d_max - d_max // 2
            else:
                center = 2 * upsample_ancestor(best, *left.shape[-2:], 2)  # twice the parent's disparity
                radius = self.radius
            offsets = torch.arange(-radius, radius + 1, device=left.device).view(1, -1, 1, 1)
            cand = center + offsets
            inside = (cand >= 0) & (cand <= d_max)
            scores = torch.gather(volume, 1, cand.clamp(0, d_max))
            scores = torch.where(inside, scores, torch.full_like(scores, -math.inf))
            if margin is None:  # the coarsest level searched the whole range
                margin = peak_margin(scores.detach())
            pick = scores.argmax(1, keepdim=True)
            best = torch.gather(cand, 1, pick)
            best = torch.where(inside.any(1, keepdim=True), best, torch.zeros_like(best))
        truncated, support = cost_volume_truncate(volume, best.to(volume.dtype), self.radius)
        return MatchResult(best.to(volume.dtype), truncated, support), margin

    # -- numba path: only the candidates are evaluated -------------------------------------
    def _numba_frame(self, pyr_l: list[torch.Tensor], pyr_r: list[torch.Tensor], b: int) -> tuple:
        """Frame ``b``'s search: ``(best, volume, support)``, the coarsest level's peak margin
        and level 0's left window statistics (mean, variance), all NumPy arrays."""
        import numba

        from kstereo.matching import _zncc_band as band
        from kstereo.matching import _zncc_kernel as kernel

        half = self.window // 2
        best = None
        for level in reversed(range(self.levels)):
            left = np.ascontiguousarray(pyr_l[level][b].detach().float().numpy())
            right = np.ascontiguousarray(pyr_r[level][b].detach().float().numpy())
            d_max = self._level_max(level)
            stats = (*kernel.window_stats(left, half), *kernel.window_stats(right, half))
            if best is None:
                center = np.full(left.shape[1:], d_max // 2, np.int64)
                radius = d_max - d_max // 2
            else:
                center = band.upsample_center(best, *left.shape[1:])
                radius = self.radius
            best, volume, support, margin = band.band_search(
                left,
                right,
                np.ascontiguousarray(center),
                radius,
                d_max,
                half,
                self.eps,
                *stats,
                level == 0 and radius == self.radius,
                level == self.levels - 1,  # the peak margin: the coarsest level's full search only
                2 * numba.get_num_threads(),  # few large chunks: each owns a column cache
            )
            if level == self.levels - 1:
                coarse_margin = margin
        if self.levels == 1:  # the full search had its own radius: truncate separately
            # left, right and stats still hold level 0, the loop's last level
            cand = best[None] + np.arange(-self.radius, self.radius + 1)[:, None, None]
            volume, _ = kernel.zncc_at_candidates(
                left, right, np.ascontiguousarray(cand), half, self.eps, *stats, 2 * numba.get_num_threads()
            )
            support = (cand >= 0) & (cand <= self.max_disparity)
            volume = np.where(support, volume, 0.0).astype(np.float32)
        return (best, volume, support), coarse_margin, stats[:2]

    # Kept out of Dynamo's tracing: it converts to NumPy and calls numba's dispatchers, which
    # Dynamo cannot trace (it fails inside the dispatcher on the kernels' first call in a
    # process). A compiled module holding the matcher runs this part eagerly, a graph break;
    # the torch path stays traceable.
    @torch.compiler.disable
    def _forward_numba(self, pyr_l: list[torch.Tensor], pyr_r: list[torch.Tensor], cues: bool = False):
        """``(MatchResult, coarsest peak margin, level-0 left window moments or None)``."""
        dtype, device = pyr_l[0].dtype, pyr_l[0].device
        frames = [self._numba_frame(pyr_l, pyr_r, b) for b in range(pyr_l[0].shape[0])]
        outputs = [f[0] for f in frames]
        margins = [torch.from_numpy(f[1]) for f in frames]
        moments = [(torch.from_numpy(f[2][0]), torch.from_numpy(f[2][1])) for f in frames]

        def batch(i: int) -> torch.Tensor:  # one frame: a view of the kernel's array, no copy
            return (
                torch.from_numpy(outputs[0][i])[None]
                if len(outputs) == 1
                else torch.stack([torch.from_numpy(o[i]) for o in outputs])
            )

        disparity, volume, support = batch(0)[:, None], batch(1), batch(2)
        match = MatchResult(
            disparity.to(device=device, dtype=dtype),
            volume.to(device=device, dtype=dtype),
            support.to(device=device, dtype=dtype),
        )
        margin = torch.stack(margins)[:, None].to(device=device, dtype=dtype)
        if not cues:
            return match, margin, None
        half = self.window // 2
        height, width = pyr_l[0].shape[-2:]

        def full_size(index: int) -> torch.Tensor:  # the kernel fills full windows only
            interior = torch.stack([m[index] for m in moments])[:, None, half : height - half, half : width - half]
            return replicate_interior(interior.to(device=device, dtype=dtype), half)

        return match, margin, (full_size(0), full_size(1).clamp_min(0).sqrt())
