"""Self-supervised objectives: what a refiner can learn from unlabelled pairs.

- :func:`photometric_zncc_loss`: the right view sampled at the refined sub-pixel disparity
  against the left, compared by windowed ZNCC (gain- and offset-free, as real pairs need),
  with the pixels the right camera cannot see (occlusions, the frame's edge) left out.
  Interpolation biases the optimum: on band-limited textures (``tests/losses``) Keys' cubic
  and linear sampling pull it toward half-integers by up to 0.025-0.05 px, Lanczos-3 by at
  most 0.005-0.01 px, hence the default ``interpolation="lanczos"``. ``symmetric=True``
  samples both views by the same fraction instead of the right one alone; measured, it does
  not reduce that bias (it doubles it for cubic), so it is off by default.
- :func:`left_right_difference` / :func:`left_right_consistency_loss`: the left disparity
  against the right view's, sampled where the left one points.
- :func:`outlier_self_labels` / :func:`self_label_bce`: labels for ``p_out`` from what needs no
  ground truth (left-right disagreement, the photometric residual, the full-search margin).
- :func:`l2_sp` / :class:`PosteriorPull`: a pull toward reference weights (the shipped
  posterior's means), so a few pairs cannot wreck the refiner.

Conventions as everywhere in kstereo: a left pixel at column ``x`` matches the right pixel at
``x - d``; pixel centres at integer coordinates.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import nn

from kstereo.core.checks import check_finite_number, check_float_tensor, check_odd, check_shape

__all__ = [
    "LeftRightConsistencyLoss",
    "OutlierSelfLabelLoss",
    "PhotometricZNCCLoss",
    "PosteriorPull",
    "l2_sp",
    "left_right_consistency_loss",
    "left_right_difference",
    "occlusion_mask",
    "outlier_self_labels",
    "photometric_zncc_cost",
    "photometric_zncc_loss",
    "sample_rows",
    "self_label_bce",
]

_INTERPOLATIONS = ("lanczos", "cubic", "linear")
_REDUCTIONS = ("mean", "sum", "none")


def _check_reduction(reduction: str) -> None:
    if reduction not in _REDUCTIONS:
        raise ValueError(f"reduction must be 'mean', 'sum' or 'none', got {reduction!r}")


def _check_map(x: torch.Tensor, name: str) -> None:
    check_shape(x, name, ["B", "1", "H", "W"])
    check_float_tensor(x, name)


def _check_mask(mask: torch.Tensor | None, like: torch.Tensor) -> None:
    if mask is None:
        return
    if not isinstance(mask, torch.Tensor):
        raise TypeError(f"mask must be a tensor or None, got {type(mask).__name__}")
    if mask.shape != like.shape:
        raise ValueError(f"mask must have shape {tuple(like.shape)}, got {tuple(mask.shape)}")


def _reduce(values: torch.Tensor, weight: torch.Tensor, reduction: str) -> torch.Tensor:
    if reduction == "none":
        return values * weight
    total = (values * weight).sum()
    return total if reduction == "sum" else total / weight.sum().clamp_min(1.0)


def _columns(like: torch.Tensor) -> torch.Tensor:
    return torch.arange(like.shape[-1], device=like.device, dtype=like.dtype).view(1, 1, 1, -1)


def sample_rows(image: torch.Tensor, columns: torch.Tensor, interpolation: str = "lanczos") -> torch.Tensor:
    r"""``image`` sampled along its rows at sub-pixel ``columns`` (differentiable in both).

    Lanczos is the 6-tap Lanczos-3 kernel (its weights normalised to sum to 1), cubic Keys'
    cubic convolution (:math:`a = -1/2`), linear the two-tap interpolation; columns beyond
    the image take its edge values (see :func:`photometric_zncc_cost` for the mask that
    leaves them out).

    Args:
        image: the image to sample, :math:`(B, C, H, W_{in})`.
        columns: where to sample each output pixel's row, :math:`(B, 1, H, W)`.
        interpolation: ``"lanczos"``, ``"cubic"`` or ``"linear"``.

    Shape:
        - image: :math:`(B, C, H, W_{in})`; columns: :math:`(B, 1, H, W)`
        - Output: :math:`(B, C, H, W)`

    Example:
        >>> row = torch.arange(6.0).view(1, 1, 1, 6)
        >>> sample_rows(row, torch.tensor([[[[1.5, 2.25]]]]), "cubic").tolist()
        [[[[1.5, 2.25]]]]
    """
    check_shape(image, "image", ["B", "C", "H", "W"])
    check_float_tensor(image, "image")
    check_shape(columns, "columns", ["B", "1", "H", "W"])
    check_float_tensor(columns, "columns")
    if interpolation not in _INTERPOLATIONS:
        raise ValueError(f"interpolation must be 'lanczos', 'cubic' or 'linear', got {interpolation!r}")
    if columns.shape[0] != image.shape[0] or columns.shape[2] != image.shape[2]:
        raise ValueError(f"columns {tuple(columns.shape)} must share B and H with image {tuple(image.shape)}")
    if columns.dtype != image.dtype:
        raise TypeError(f"columns are {columns.dtype}, image is {image.dtype}: give both one float type")
    base = torch.floor(columns.detach())
    t = columns - base
    base = base.long()
    if interpolation == "linear":
        offsets, weights = (0, 1), (1 - t, t)
    elif interpolation == "lanczos":
        offsets = (-2, -1, 0, 1, 2, 3)
        raw = []
        for k in offsets:
            x = t - k
            small = x.abs() < 1e-6
            safe = torch.where(small, torch.ones_like(x), x)
            w = 3 * torch.sin(math.pi * safe) * torch.sin(math.pi * safe / 3) / (math.pi**2 * safe * safe)
            raw.append(torch.where(small, torch.ones_like(x), w))
        total = sum(raw)
        weights = tuple(w / total for w in raw)
    else:
        t2, t3 = t * t, t * t * t
        offsets = (-1, 0, 1, 2)
        weights = (-0.5 * t3 + t2 - 0.5 * t, 1.5 * t3 - 2.5 * t2 + 1, -1.5 * t3 + 2 * t2 + 0.5 * t, 0.5 * t3 - 0.5 * t2)
    last = image.shape[-1] - 1
    channels = image.shape[1]
    out = None
    for offset, weight in zip(offsets, weights, strict=True):
        index = (base + offset).clamp(0, last).expand(-1, channels, -1, -1)
        term = torch.gather(image, 3, index) * weight
        out = term if out is None else out + term
    return out


def occlusion_mask(disparity: torch.Tensor, tolerance: float = 0.0) -> torch.Tensor:
    r"""The left pixels the right camera sees: every pixel to their right lands right of their match.

    A left pixel at :math:`x` whose match :math:`x - d(x)` is not left of the match of some
    pixel :math:`x' > x` (by more than ``-tolerance``) is hidden in the right view behind the
    nearer surface at :math:`x'` (the ordering constraint); a tie goes to the nearer surface.

    Args:
        disparity: the left view's disparity.
        tolerance: an ordering violation (px) below it still counts as visible (0: none does).

    Shape:
        - Input: :math:`(B, 1, H, W)`
        - Output: :math:`(B, 1, H, W)` bool, ``True`` where visible

    Example:
        >>> d = torch.tensor([[[[2.0, 2.0, 2.0, 6.0, 6.0, 6.0]]]])  # a near surface on the right
        >>> occlusion_mask(d).int().tolist()
        [[[[0, 0, 0, 1, 1, 1]]]]
    """
    _check_map(disparity, "disparity")
    check_finite_number(tolerance, "tolerance", minimum=0.0)
    target = (_columns(disparity) - disparity).detach()
    # the smallest target of the pixels strictly to the right (inf for the last column)
    right_min = torch.flip(torch.cummin(torch.flip(target, [-1]), -1).values, [-1])
    right_min = torch.cat([right_min[..., 1:], torch.full_like(right_min[..., :1], float("inf"))], -1)
    return right_min > target - tolerance


def _window_zncc(a: torch.Tensor, b: torch.Tensor, window: int, eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """ZNCC of ``a`` and ``b`` over each ``window x window`` neighbourhood, all channels one vector;
    and whether both windows have variance above ``eps``."""
    half = window // 2

    def mean(x: torch.Tensor) -> torch.Tensor:
        # the channel mean first, then a separable box: the same window mean, far fewer operations
        x = F.pad(x.mean(1, keepdim=True), (half,) * 4, mode="replicate")
        return F.avg_pool2d(F.avg_pool2d(x, (1, window), stride=1), (window, 1), stride=1)

    mu_a, mu_b = mean(a), mean(b)
    var_a = (mean(a * a) - mu_a * mu_a).clamp_min(0)
    var_b = (mean(b * b) - mu_b * mu_b).clamp_min(0)
    cov = mean(a * b) - mu_a * mu_b
    textured = (var_a > eps) & (var_b > eps)
    # the floor only guards flat windows, which do not count (their gradient stays finite)
    zncc = cov / torch.sqrt((var_a * var_b).clamp_min(eps * eps))
    return zncc.clamp(-1, 1), textured


def _full_windows(mask: torch.Tensor, window: int) -> torch.Tensor:
    """Pixels whose whole window lies inside ``mask`` (and inside the frame)."""
    half = window // 2
    inside = F.avg_pool2d(F.pad(mask.float(), (half,) * 4), window, stride=1)
    return inside > 1 - 0.5 / window**2


def photometric_zncc_cost(
    left: torch.Tensor,
    right: torch.Tensor,
    disparity: torch.Tensor,
    window: int = 7,
    mask: torch.Tensor | None = None,
    symmetric: bool = False,
    occlusion: bool = True,
    interpolation: str = "lanczos",
    eps: float = 1e-4,
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Per-pixel photometric cost :math:`(1 - \mathrm{ZNCC}) / 2` of a disparity map, and where it counts.

    The right view is sampled at :math:`x - d(x)` along each row (:func:`sample_rows`) and
    compared with the left over a ``window x window`` window by zero-mean normalised
    cross-correlation (all channels one vector), which ignores the gain and offset
    differences of real pairs. Every pixel of the window brings its own disparity, so the
    cost follows slanted surfaces (ActiveStereoNet's reconstruction loss, with ZNCC in place of
    local contrast normalisation). With ``symmetric`` the left view is sampled at
    :math:`x + a` and the right at :math:`x + a - d`, :math:`a = (d - \mathrm{round}(d)) / 2`:
    both are then interpolated by the same fraction (measured: no less biased, see the module).

    Args:
        left, right: the pair.
        disparity: the left view's disparity (px).
        window: odd side of the ZNCC window.
        mask: pixels that may count (``None``: all).
        symmetric: sample both views (see above); ``False`` samples the right view only.
        occlusion: leave out pixels the right camera cannot see (:func:`occlusion_mask`).
        interpolation: ``"lanczos"``, ``"cubic"`` or ``"linear"`` (:func:`sample_rows`).
        eps: variance floor: windows flatter than it do not count.

    Returns:
        ``(cost, valid)``: the cost in [0, 1] and the bool map of the pixels it is defined at
        (the whole window sampled inside the right frame, visible, textured and in ``mask``).

    Shape:
        - left, right: :math:`(B, C, H, W)`; disparity, mask: :math:`(B, 1, H, W)`
        - Output: two :math:`(B, 1, H, W)` tensors

    Example:
        >>> left = torch.rand(1, 1, 16, 32, dtype=torch.float64)
        >>> right = torch.roll(left, -3, dims=-1)  # every left pixel matches 3 px to its left
        >>> cost, valid = photometric_zncc_cost(left, right, torch.full((1, 1, 16, 32), 3.0, dtype=torch.float64))
        >>> bool(valid.any()), float(cost[valid].max()) < 1e-6
        (True, True)
    """
    for name, image in (("left", left), ("right", right)):
        check_shape(image, name, ["B", "C", "H", "W"])
        check_float_tensor(image, name)
    _check_map(disparity, "disparity")
    if left.shape != right.shape:
        raise ValueError(f"left {tuple(left.shape)} and right {tuple(right.shape)} must have the same shape")
    if disparity.shape[0] != left.shape[0] or disparity.shape[-2:] != left.shape[-2:]:
        raise ValueError(
            f"disparity {tuple(disparity.shape)} must share B, H and W with the images {tuple(left.shape)}"
        )
    if disparity.dtype != left.dtype or right.dtype != left.dtype:
        raise TypeError(f"left, right and disparity must share one float type, got {left.dtype}, {right.dtype}, "
                        f"{disparity.dtype}")  # fmt: skip
    check_odd(window, "window")
    check_finite_number(eps, "eps", minimum=0.0)
    _check_mask(mask, disparity)
    columns = _columns(disparity)
    shift = (disparity - torch.round(disparity.detach())) / 2 if symmetric else torch.zeros_like(disparity)
    source = columns + shift - disparity
    sampled_right = sample_rows(right, source, interpolation)
    sampled_left = sample_rows(left, columns + shift, interpolation) if symmetric else left
    last = left.shape[-1] - 1
    usable = (source.detach() >= 0) & (source.detach() <= last)
    if occlusion:
        usable = usable & occlusion_mask(disparity)
    if mask is not None:
        usable = usable & mask.bool()
    zncc, textured = _window_zncc(sampled_left, sampled_right, window, eps)
    valid = _full_windows(usable, window) & textured
    return (1 - zncc) / 2, valid


def photometric_zncc_loss(
    left: torch.Tensor,
    right: torch.Tensor,
    disparity: torch.Tensor,
    window: int = 7,
    mask: torch.Tensor | None = None,
    symmetric: bool = False,
    occlusion: bool = True,
    interpolation: str = "lanczos",
    eps: float = 1e-4,
    reduction: str = "mean",
) -> torch.Tensor:
    r"""The photometric cost of :func:`photometric_zncc_cost`, reduced over the pixels where it counts.

    Args:
        left, right, disparity, window, mask, symmetric, occlusion, interpolation, eps: as
            :func:`photometric_zncc_cost`.
        reduction: ``"mean"`` (over the valid pixels; 0 if there are none), ``"sum"`` or
            ``"none"`` (the cost map, 0 where it does not count).

    Shape:
        - left, right: :math:`(B, C, H, W)`; disparity, mask: :math:`(B, 1, H, W)`
        - Output: a scalar, or :math:`(B, 1, H, W)` with ``"none"``

    Example:
        >>> left = torch.rand(1, 3, 16, 32)
        >>> right = torch.roll(left, -4, dims=-1)
        >>> good = photometric_zncc_loss(left, right, torch.full((1, 1, 16, 32), 4.0))
        >>> bad = photometric_zncc_loss(left, right, torch.full((1, 1, 16, 32), 4.5))
        >>> bool(good < bad)
        True
    """
    _check_reduction(reduction)
    cost, valid = photometric_zncc_cost(left, right, disparity, window, mask, symmetric, occlusion, interpolation, eps)
    return _reduce(cost, valid.to(cost.dtype), reduction)


class PhotometricZNCCLoss(nn.Module):
    r"""Module form of :func:`photometric_zncc_loss`.

    Args:
        window, symmetric, occlusion, interpolation, eps, reduction: as :func:`photometric_zncc_loss`.

    Shape:
        - left, right: :math:`(B, C, H, W)`; disparity, mask: :math:`(B, 1, H, W)`
        - Output: a scalar, or :math:`(B, 1, H, W)` with ``"none"``

    Example:
        >>> left = torch.rand(2, 1, 16, 24)
        >>> loss = PhotometricZNCCLoss(window=5)(left, torch.roll(left, -2, dims=-1), torch.full((2, 1, 16, 24), 2.0))
        >>> float(loss) < 1e-4
        True
    """

    def __init__(
        self,
        window: int = 7,
        symmetric: bool = False,
        occlusion: bool = True,
        interpolation: str = "lanczos",
        eps: float = 1e-4,
        reduction: str = "mean",
    ) -> None:
        super().__init__()
        check_odd(window, "window")
        _check_reduction(reduction)
        if interpolation not in _INTERPOLATIONS:
            raise ValueError(f"interpolation must be 'lanczos', 'cubic' or 'linear', got {interpolation!r}")
        self.window, self.symmetric, self.occlusion = window, symmetric, occlusion
        self.interpolation, self.eps, self.reduction = interpolation, eps, reduction

    def forward(
        self, left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        return photometric_zncc_loss(left, right, disparity, self.window, mask, self.symmetric, self.occlusion,
                                     self.interpolation, self.eps, self.reduction)  # fmt: skip

    def extra_repr(self) -> str:
        return f"window={self.window}, symmetric={self.symmetric}, occlusion={self.occlusion}"


def left_right_difference(d_left: torch.Tensor, d_right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    r""":math:`|d_L(x) - d_R(x - d_L(x))|` (the right map linearly interpolated), and where it is defined.

    ``d_right`` is the right view's disparity in its own frame (a right pixel at :math:`x`
    matches the left pixel at :math:`x + d`), as the matcher gives for the mirrored pair
    ``(flip(right), flip(left))`` flipped back.

    Shape:
        - Input: d_left, d_right :math:`(B, 1, H, W)`
        - Output: the difference (float) and the map of left pixels pointing inside the right
          frame (bool), both :math:`(B, 1, H, W)`

    Example:
        >>> d = torch.full((1, 1, 4, 10), 2.0)
        >>> diff, inside = left_right_difference(d, d)
        >>> float(diff[inside].max()), inside[0, 0, 0].tolist()[:3]
        (0.0, [False, False, True])
    """
    _check_map(d_left, "d_left")
    _check_map(d_right, "d_right")
    if d_left.shape != d_right.shape:
        raise ValueError(f"d_left {tuple(d_left.shape)} and d_right {tuple(d_right.shape)} must have the same shape")
    if d_left.dtype != d_right.dtype:
        raise TypeError(f"d_left is {d_left.dtype}, d_right {d_right.dtype}: give both one float type")
    source = _columns(d_left) - d_left
    inside = (source.detach() >= 0) & (source.detach() <= d_left.shape[-1] - 1)
    return (d_left - sample_rows(d_right, source, "linear")).abs(), inside


def left_right_consistency_loss(
    d_left: torch.Tensor,
    d_right: torch.Tensor,
    mask: torch.Tensor | None = None,
    max_difference: float | None = 2.0,
    reduction: str = "mean",
) -> torch.Tensor:
    r"""Left-right consistency: :func:`left_right_difference` reduced over the pixels where it counts.

    Args:
        d_left, d_right: the two views' disparities (see :func:`left_right_difference`).
        mask: pixels that may count (``None``: all).
        max_difference: pixels that disagree by more (occlusions, mismatches) do not count;
            ``None``: every pixel counts.
        reduction: ``"mean"``, ``"sum"`` or ``"none"``.

    Shape:
        - Input: :math:`(B, 1, H, W)` each
        - Output: a scalar, or :math:`(B, 1, H, W)` with ``"none"``

    Example:
        >>> d = torch.full((1, 1, 4, 10), 2.0)
        >>> float(left_right_consistency_loss(d + 0.25, d))
        0.25
    """
    _check_reduction(reduction)
    _check_mask(mask, d_left)
    if max_difference is not None:
        check_finite_number(max_difference, "max_difference", minimum=0.0, strict=True)
    difference, inside = left_right_difference(d_left, d_right)
    counted = inside if mask is None else inside & mask.bool()
    if max_difference is not None:
        counted = counted & (difference.detach() <= max_difference)
    return _reduce(difference, counted.to(difference.dtype), reduction)


class LeftRightConsistencyLoss(nn.Module):
    r"""Module form of :func:`left_right_consistency_loss`.

    Shape:
        - Input: :math:`(B, 1, H, W)` each
        - Output: a scalar, or :math:`(B, 1, H, W)` with ``"none"``

    Example:
        >>> d = torch.full((1, 1, 4, 10), 3.0)
        >>> float(LeftRightConsistencyLoss()(d, d))
        0.0
    """

    def __init__(self, max_difference: float | None = 2.0, reduction: str = "mean") -> None:
        super().__init__()
        _check_reduction(reduction)
        self.max_difference, self.reduction = max_difference, reduction

    def forward(self, d_left: torch.Tensor, d_right: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        return left_right_consistency_loss(d_left, d_right, mask, self.max_difference, self.reduction)


def outlier_self_labels(
    lr_difference: torch.Tensor,
    photometric_cost: torch.Tensor,
    full_search_margin: torch.Tensor | None = None,
    inlier_difference: float = 0.5,
    outlier_difference: float = 2.0,
    inlier_cost: float = 0.1,
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Outlier labels without ground truth, where the evidence is clear, and where it is.

    A pixel is labelled an **outlier** when the two views disagree by more than
    ``outlier_difference`` px or another disparity of the whole range matches better
    (``full_search_margin < 0``); an **inlier** when the views agree within
    ``inlier_difference`` px, the photometric cost is at most ``inlier_cost`` and no other
    disparity matches better. The rest is left unlabelled (non-finite inputs included).

    Args:
        lr_difference: :func:`left_right_difference` (``inf`` where there is none).
        photometric_cost: :func:`photometric_zncc_cost`'s cost.
        full_search_margin: :func:`~kstereo.matching.verification.full_search_margin`, or ``None``.
        inlier_difference, outlier_difference, inlier_cost: the thresholds above.

    Returns:
        ``(labels, known)``: 1.0 for an outlier, 0.0 for an inlier; bool map of the labelled pixels.

    Shape:
        - Input: :math:`(B, 1, H, W)` each
        - Output: two :math:`(B, 1, H, W)` tensors

    Example:
        >>> diff = torch.tensor([[[[0.1, 5.0, 1.0]]]])
        >>> labels, known = outlier_self_labels(diff, torch.tensor([[[[0.02, 0.3, 0.05]]]]))
        >>> labels.tolist(), known.tolist()
        ([[[[0.0, 1.0, 0.0]]]], [[[[True, True, False]]]])
    """
    _check_map(lr_difference, "lr_difference")
    _check_map(photometric_cost, "photometric_cost")
    check_finite_number(inlier_difference, "inlier_difference", minimum=0.0)
    check_finite_number(outlier_difference, "outlier_difference", minimum=inlier_difference)
    check_finite_number(inlier_cost, "inlier_cost", minimum=0.0)
    if photometric_cost.shape != lr_difference.shape:
        raise ValueError(f"photometric_cost {tuple(photometric_cost.shape)} must have lr_difference's shape "
                         f"{tuple(lr_difference.shape)}")  # fmt: skip
    finite = torch.isfinite(lr_difference) & torch.isfinite(photometric_cost)
    outlier = finite & (lr_difference > outlier_difference)
    better_elsewhere = torch.zeros_like(outlier)
    if full_search_margin is not None:
        _check_map(full_search_margin, "full_search_margin")
        _check_mask(full_search_margin, lr_difference)
        better_elsewhere = full_search_margin < 0
        outlier = outlier | better_elsewhere
    inlier = finite & (lr_difference <= inlier_difference) & (photometric_cost <= inlier_cost) & ~better_elsewhere
    return outlier.to(lr_difference.dtype), outlier | inlier


def self_label_bce(
    p_out: torch.Tensor, labels: torch.Tensor, known: torch.Tensor, reduction: str = "mean", eps: float = 1e-6
) -> torch.Tensor:
    r"""Binary cross-entropy of ``p_out`` against :func:`outlier_self_labels` on the labelled pixels.

    Args:
        p_out: outlier probabilities in [0, 1].
        labels: 1 for an outlier, 0 for an inlier.
        known: the labelled pixels.
        reduction: ``"mean"`` (over the labelled pixels), ``"sum"`` or ``"none"``.
        eps: ``p_out`` is clamped to ``[eps, 1 - eps]``.

    Shape:
        - Input: :math:`(B, 1, H, W)` each
        - Output: a scalar, or :math:`(B, 1, H, W)` with ``"none"``

    Example:
        >>> p = torch.tensor([[[[0.5, 0.5]]]])
        >>> round(float(self_label_bce(p, torch.tensor([[[[0.0, 1.0]]]]), torch.tensor([[[[True, True]]]]))), 4)
        0.6931
    """
    _check_reduction(reduction)
    _check_map(p_out, "p_out")
    _check_map(labels, "labels")
    _check_mask(known, p_out)
    if labels.shape != p_out.shape:
        raise ValueError(f"labels {tuple(labels.shape)} must have p_out's shape {tuple(p_out.shape)}")
    p = p_out.clamp(eps, 1 - eps)
    bce = -(labels * torch.log(p) + (1 - labels) * torch.log1p(-p))
    return _reduce(bce, known.to(bce.dtype), reduction)


class OutlierSelfLabelLoss(nn.Module):
    r"""Self-labels (:func:`outlier_self_labels`) and their cross-entropy (:func:`self_label_bce`) in one module.

    Shape:
        - Input: p_out, lr_difference, photometric_cost (, full_search_margin): :math:`(B, 1, H, W)`
        - Output: a scalar, or :math:`(B, 1, H, W)` with ``"none"``

    Example:
        >>> loss = OutlierSelfLabelLoss()
        >>> p = torch.tensor([[[[0.01, 0.99]]]])
        >>> float(loss(p, torch.tensor([[[[0.1, 5.0]]]]), torch.tensor([[[[0.01, 0.4]]]]))) < 0.02
        True
    """

    def __init__(
        self,
        inlier_difference: float = 0.5,
        outlier_difference: float = 2.0,
        inlier_cost: float = 0.1,
        reduction: str = "mean",
    ) -> None:
        super().__init__()
        _check_reduction(reduction)
        self.inlier_difference, self.outlier_difference = inlier_difference, outlier_difference
        self.inlier_cost, self.reduction = inlier_cost, reduction

    def forward(
        self,
        p_out: torch.Tensor,
        lr_difference: torch.Tensor,
        photometric_cost: torch.Tensor,
        full_search_margin: torch.Tensor | None = None,
    ) -> torch.Tensor:
        thresholds = (self.inlier_difference, self.outlier_difference, self.inlier_cost)
        labels, known = outlier_self_labels(lr_difference, photometric_cost, full_search_margin, *thresholds)
        return self_label_bce(p_out, labels, known, self.reduction)


def l2_sp(
    parameters: Mapping[str, torch.Tensor], reference: Mapping[str, torch.Tensor], scale: float = 1.0
) -> torch.Tensor:
    r"""L2-SP: :math:`\sum_i \lVert (\theta_i - \theta^0_i) / s \rVert^2 / 2`, the negative log of a
    Gaussian prior of scale :math:`s` centred on reference weights :math:`\theta^0`.

    Args:
        parameters: the weights, by name.
        reference: the reference weights, by the same names (every name of ``parameters``).
        scale: :math:`s` (in the weights' units).

    Shape:
        - Input: tensors of any shape, each as its reference's
        - Output: a scalar

    Example:
        >>> float(l2_sp({"w": torch.tensor([1.0, 3.0])}, {"w": torch.tensor([1.0, 1.0])}, scale=2.0))
        0.5
    """
    check_finite_number(scale, "scale", minimum=0.0, strict=True)
    missing = sorted(set(parameters) - set(reference))
    if missing:
        raise ValueError(f"reference has no weights for {missing[:6]}")
    total = None
    for name, value in parameters.items():
        ref = reference[name]
        if not isinstance(value, torch.Tensor) or not isinstance(ref, torch.Tensor):
            raise TypeError(f"{name}: weights must be tensors")
        if value.shape != ref.shape:
            raise ValueError(f"{name}: shape {tuple(value.shape)} differs from the reference's {tuple(ref.shape)}")
        term = ((value - ref.to(value)) / scale).pow(2).sum() / 2
        total = term if total is None else total + term
    if total is None:
        raise ValueError("l2_sp needs at least one weight")
    return total


class PosteriorPull(nn.Module):
    r"""L2-SP toward a model's weights as they are now (:func:`l2_sp`): the shipped posterior's
    means as the prior's centre while the trainable weights adapt.

    Args:
        model: the model whose current weights become the reference.
        scale: :math:`s` of :func:`l2_sp`.
        names: the parameter names to pull (``None``: those that require a gradient now).

    Shape:
        - Input: the model (its current weights are compared with the reference)
        - Output: a scalar

    Example:
        >>> layer = nn.Linear(2, 1)
        >>> pull = PosteriorPull(layer, scale=0.1)
        >>> float(pull(layer).detach())
        0.0
        >>> with torch.no_grad():
        ...     _ = layer.bias.add_(0.1)
        >>> round(float(pull(layer).detach()), 4)
        0.5
    """

    def __init__(self, model: nn.Module, scale: float = 1.0, names: list[str] | None = None) -> None:
        super().__init__()
        check_finite_number(scale, "scale", minimum=0.0, strict=True)
        params = dict(model.named_parameters())
        names = [n for n, p in params.items() if p.requires_grad] if names is None else list(names)
        unknown = [n for n in names if n not in params]
        if unknown:
            raise ValueError(f"the model has no parameters {unknown[:6]}")
        if not names:
            raise ValueError("PosteriorPull needs at least one parameter to pull")
        self.scale, self.names = float(scale), names
        for i, name in enumerate(names):
            self.register_buffer(f"reference_{i}", params[name].detach().clone())

    def reference(self) -> dict[str, torch.Tensor]:
        """The reference weights by parameter name."""
        return {name: getattr(self, f"reference_{i}") for i, name in enumerate(self.names)}

    def forward(self, model: nn.Module) -> torch.Tensor:
        params = dict(model.named_parameters())
        missing = [n for n in self.names if n not in params]
        if missing:
            raise ValueError(f"the model has no parameters {missing[:6]}")
        return l2_sp({n: params[n] for n in self.names}, self.reference(), self.scale)

    def extra_repr(self) -> str:
        return f"{len(self.names)} parameters, scale={self.scale}"
