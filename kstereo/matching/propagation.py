"""Hypothesis propagation: neighbours' disparities re-tested at full resolution.

The coarse-to-fine search decides each pixel's disparity at the coarsest level, where a 7 px
window spans 28 px of the image. Next to a strongly textured surface that window is ruled by
it, so the surface's disparity spreads far into a weakly textured neighbour (coarse window
fattening), and the finer levels, which search only ``+- radius`` around it, cannot leave it.
Such a match looks sound at the pixel: a clear ZNCC peak, consistent neighbours, and the
refiner validates it. Re-testing the disparities of neighbours 4, 8 and 16 px away with the
full-resolution window finds the weak surface's own disparity wherever its texture carries
a better score, and a few rounds carry it across the fattened band.

It does not help where a whole surface of repetitive texture is matched at a wrong period: no
neighbour holds a better hypothesis there. Measured on the test scenes of every render profile
and on Motorcycle with the shipped refiner (``docs/results/domains.md``): ECE 0.019-0.026 on
every profile but ``passive``, 0.048 on Motorcycle (0.070 without), ``ambient`` 0.172 px
instead of 0.201 px. It costs more than the rest of the matching
(``docs/results/implementation_timings.md``), so it is opt-in.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from kstereo.core.checks import check_finite_number, check_shape
from kstereo.layers.truncate import cost_volume_truncate
from kstereo.matching._backend import compiled_kernels_apply
from kstereo.matching.zncc import DEFAULT_EPS

__all__ = ["PROPAGATION_DISTANCES", "neighbour_offsets", "propagate_hypotheses", "propagate_match"]

#: Distances (px) of the re-tested neighbours, in 8 directions each: past a full-resolution
#: window (4) up to the coarsest level's (16 px = 4 coarse pixels, its window's half width + 1).
PROPAGATION_DISTANCES = (4, 8, 16)


def neighbour_offsets(distances: tuple[int, ...] = PROPAGATION_DISTANCES) -> tuple[tuple[int, int], ...]:
    """``(dy, dx)`` of the re-tested neighbours: 8 directions at each distance.

    Example:
        >>> len(neighbour_offsets()), neighbour_offsets((2,))[:3]
        (24, ((-2, -2), (-2, 0), (-2, 2)))
    """
    return tuple((dy * s, dx * s) for s in distances for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx)


def propagate_hypotheses(
    left: torch.Tensor,
    right: torch.Tensor,
    disparity: torch.Tensor,
    cost_volume: torch.Tensor,
    support: torch.Tensor,
    max_disparity: int,
    window: int = 7,
    iterations: int = 3,
    margin: float = 0.1,
    eps: float = DEFAULT_EPS,
    backend: str = "auto",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A pixel adopts a neighbour's disparity where its full-resolution ZNCC is higher; where
    it did, the ``+- radius`` band around the new disparity is searched and truncated again.

    Args:
        left, right: the pair as the matcher centres it (:math:`(B, C, H, W)`, float).
        disparity, cost_volume, support: the matcher's :class:`~kstereo.matching.MatchResult`.
        max_disparity, window: the matcher's settings (the radius is the volume's).
        iterations: rounds of propagation (each reads the previous round's map).
        margin: a neighbour's disparity must beat the pixel's own ZNCC by more than this: the
            best of two dozen noisy scores beats the right one by chance on noisy images.
        eps: the matcher's texture threshold on the product of the window variances.
        backend: ``"auto"`` (the numba kernel for CPU tensors outside autograd, else the
            PyTorch reference, which reads every score from the full ZNCC volume), ``"numba"``
            or ``"torch"``.

    Returns:
        ``(disparity, cost_volume, support)``, the input's wherever the disparity stays. Only
        pixels whose windows lie inside both images, for every disparity re-scored (the
        candidate ``+- 2 radius``), take part.

    Shape:
        - left, right: :math:`(B, C, H, W)`; disparity :math:`(B, 1, H, W)`;
          cost_volume, support: :math:`(B, 2r+1, H, W)`
        - Output: the same shapes

    Example:
        >>> from kstereo.layers.truncate import cost_volume_truncate
        >>> _ = torch.manual_seed(0)
        >>> left = torch.rand(1, 1, 40, 90) - 0.5
        >>> right = torch.roll(left, -6, dims=-1)  # the true disparity is 6 everywhere
        >>> d = torch.full((1, 1, 40, 90), 6.0)
        >>> d[..., 40:60] = 14.0  # a band of a wrong hypothesis
        >>> volume, support = cost_volume_truncate(torch.zeros(1, 21, 40, 90), d, 3)
        >>> fixed = propagate_hypotheses(left, right, d, volume, support, 20)[0]
        >>> bool((fixed[..., 3:-3, 40:60] == 6).all())
        True
    """
    check_finite_number(iterations, "iterations", minimum=0, integer=True)
    check_finite_number(max_disparity, "max_disparity", minimum=1, integer=True)
    check_finite_number(margin, "margin", minimum=0.0)
    if backend not in ("auto", "numba", "torch"):
        raise ValueError(f"backend must be 'auto', 'numba' or 'torch', got {backend!r}")
    _check_match(left, right, disparity, cost_volume, support)
    if iterations == 0:
        return disparity, cost_volume, support
    compiled = compiled_kernels_apply(left, right)
    if backend == "numba" and not compiled:
        raise ValueError("backend='numba' takes CPU tensors outside autograd")
    settings = (max_disparity, window, iterations, margin, eps)
    propagate = _propagate_numba if backend == "numba" or (backend == "auto" and compiled) else _propagate_torch
    return propagate(left, right, (disparity, cost_volume, support), *settings)


def _check_match(left, right, disparity, cost_volume, support) -> None:
    from kstereo.matching.zncc import check_stereo_pair

    check_stereo_pair(left, right)
    check_shape(disparity, "disparity", ["B", "1", "H", "W"])
    check_shape(cost_volume, "cost_volume", ["B", "K", "H", "W"])
    batch, _, height, width = left.shape
    if disparity.shape != (batch, 1, height, width) or cost_volume.shape[-2:] != (height, width):
        raise ValueError(
            f"disparity {tuple(disparity.shape)} and cost_volume {tuple(cost_volume.shape)} must match the "
            f"pair's B, H, W {tuple(left.shape)}"
        )
    if cost_volume.shape[1] % 2 == 0 or support.shape != cost_volume.shape:
        raise ValueError(
            f"cost_volume {tuple(cost_volume.shape)} must have 2r+1 channels and support "
            f"{tuple(support.shape)} its shape"
        )


def propagate_match(matcher, left: torch.Tensor, right: torch.Tensor, match, cues: torch.Tensor | None, **options):
    """:func:`propagate_hypotheses` on a :class:`~kstereo.matching.HierarchicalZNCCMatcher`'s
    output for ``(left, right)``; returns the new ``MatchResult`` and, if ``cues`` were given,
    the cues with the channels that read the disparity recomputed
    (:func:`~kstereo.matching.cues.refresh_cues`). ``options``: ``iterations``, ``margin``.

    Shape:
        - left, right: :math:`(B, C, H, W)`; cues: :math:`(B, 6, H, W)` or ``None``
        - Output: a ``MatchResult`` as the matcher's, and cues of the input's shape (or ``None``)

    Example:
        >>> from kstereo.matching import HierarchicalZNCCMatcher
        >>> matcher = HierarchicalZNCCMatcher(16, levels=2)
        >>> left = torch.rand(1, 1, 32, 48)
        >>> match, cues = matcher.match_with_cues(left, torch.roll(left, -4, dims=-1))
        >>> new, new_cues = propagate_match(matcher, left, torch.roll(left, -4, dims=-1), match, cues)
        >>> type(new).__name__, new_cues.shape
        ('MatchResult', torch.Size([1, 6, 32, 48]))
    """
    from kstereo.matching.cues import refresh_cues
    from kstereo.matching.zncc import center_images

    found = propagate_hypotheses(
        center_images(left),
        center_images(right),
        *match,
        matcher.max_disparity,
        matcher.window,
        eps=matcher.eps,
        **options,
    )
    new = type(match)(*found)
    if cues is None:
        return new, None
    return new, refresh_cues(cues, left, new.disparity, matcher.window, matcher.radius)


def _propagate_numba(left, right, match, max_disparity, window, iterations, margin, eps):
    """The compiled kernels, frame by frame; only the changed pixels' outputs are rewritten."""
    from kstereo.matching import _propagation_kernel as kernel
    from kstereo.matching._zncc_kernel import window_stats

    disparity, cost_volume, support = match

    half, radius = window // 2, cost_volume.shape[1] // 2
    dys, dxs = (np.array(v, np.int64) for v in zip(*neighbour_offsets(), strict=True))
    out_d, out_v, out_s = disparity.clone(), cost_volume.clone(), support.clone()
    for b in range(left.shape[0]):
        images = [np.ascontiguousarray(t[b].detach().float().numpy()) for t in (left, right)]
        stats = (*window_stats(images[0], half), *window_stats(images[1], half))
        raw = np.ascontiguousarray(disparity[b, 0].detach().cpu().numpy().astype(np.int64))
        proposed = kernel.propagate(
            *images, *stats, raw, dys, dxs, iterations, radius, max_disparity, half, eps, margin
        )
        changed = proposed != raw
        best = raw.copy()
        volume = np.zeros((2 * radius + 1, *raw.shape), np.float32)
        band = np.zeros((2 * radius + 1, *raw.shape), np.bool_)
        kernel.rebuild_band(*images, *stats, proposed, changed, radius, max_disparity, half, eps, best, volume, band)
        mask = torch.from_numpy(changed)
        out_d[b, 0][mask] = torch.from_numpy(best)[mask].to(out_d.dtype)
        out_v[b][:, mask] = torch.from_numpy(volume)[:, mask].to(out_v.dtype)
        out_s[b][:, mask] = torch.from_numpy(band)[:, mask].to(out_s.dtype)
    return out_d, out_v, out_s


def _inside(d: torch.Tensor, reach: int, half: int, max_disparity: int) -> torch.Tensor:
    """Where the windows of ``d +- reach`` lie inside both images (the kernel's rule)."""
    height, width = d.shape[-2:]
    y = torch.arange(height, device=d.device).view(-1, 1)
    x = torch.arange(width, device=d.device).view(1, -1)
    rows = (y >= half) & (y < height - half) & (x + half < width)
    return rows & (d >= 0) & (d <= max_disparity) & (x - d - reach - half >= 0)


def _propagate_torch(left, right, match, max_disparity, window, iterations, margin, eps):
    """The reference: every score read from the full ZNCC volume (any device)."""
    from kstereo.matching.zncc import zncc_volume_unchecked

    disparity, cost_volume, support = match
    half, radius = window // 2, cost_volume.shape[1] // 2
    pad, (height, width) = max(PROPAGATION_DISTANCES), disparity.shape[-2:]
    volume, valid = zncc_volume_unchecked(left, right, max_disparity, window, eps)
    scores = torch.where(valid, volume, torch.full_like(volume, -math.inf))
    raw = disparity.long()
    current = raw
    for _ in range(iterations):
        own_ok = _inside(current, 2 * radius, half, max_disparity)
        best = torch.where(own_ok, torch.gather(scores, 1, current.clamp(0, max_disparity)), -math.inf) + margin
        own_ok &= best < 1.0  # a score within the margin of 1 cannot be beaten
        following = current.clone()
        padded = torch.nn.functional.pad(current.float(), (pad,) * 4, mode="replicate").long()
        for dy, dx in neighbour_offsets():
            cand = padded[..., pad + dy : pad + dy + height, pad + dx : pad + dx + width]
            ok = own_ok & ((cand - current).abs() > 1) & _inside(cand, 2 * radius, half, max_disparity)
            z = torch.where(ok, torch.gather(scores, 1, cand.clamp(0, max_disparity)), -math.inf)
            better = z > best
            best, following = torch.where(better, z, best), torch.where(better, cand, following)
        current = following
    changed = current != raw
    offsets = torch.arange(-radius, radius + 1, device=raw.device).view(1, -1, 1, 1)
    band = current + offsets
    z = torch.gather(scores, 1, band.clamp(0, max_disparity))
    z = torch.where((band >= 0) & (band <= max_disparity), z, -math.inf)
    winner = torch.gather(band, 1, z.argmax(1, keepdim=True))
    truncated, band_support = cost_volume_truncate(torch.where(valid, volume, 0.0), winner.to(volume.dtype), radius)
    out_d = torch.where(changed, winner.to(disparity.dtype), disparity)
    out_v = torch.where(changed, truncated.to(cost_volume.dtype), cost_volume)
    out_s = torch.where(changed, band_support.to(support.dtype), support)
    return out_d, out_v, out_s
