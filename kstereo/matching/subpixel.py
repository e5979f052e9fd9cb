"""Closed-form sub-pixel baselines on the matcher's output.

Cost interpolation fits a curve through the three ZNCC values around the integer peak
(parabola, equiangular line or Gaussian); image interpolation finds the fraction of the way
to a neighbouring right window that maximises the correlation. All return
``d_raw + offset`` with the offset in ``[-0.5, 0.5]`` (cost) or ``[-1, 1]`` (image), and the
integer disparity unchanged where a neighbour is missing or the peak is not a maximum.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from kstereo.core.checks import check_finite_number, check_float_tensor, check_odd, check_shape
from kstereo.matching.zncc import center_images, check_pair_and_disparity

__all__ = ["cost_interpolation", "image_interpolation"]

_METHODS = ("parabola", "equiangular", "gaussian")


def _three_taps(
    cost_volume: torch.Tensor, support: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    check_shape(cost_volume, "cost_volume", ["B", "K", "H", "W"])
    check_float_tensor(cost_volume, "cost_volume")
    if support.shape != cost_volume.shape:
        raise ValueError(f"support must have shape {tuple(cost_volume.shape)}, got {tuple(support.shape)}")
    taps = cost_volume.shape[1]
    if taps < 3 or taps % 2 == 0:
        raise ValueError(f"cost_volume needs an odd number >= 3 of channels (2r+1), got {taps}")
    r = taps // 2
    c_m, c_0, c_p = (cost_volume[:, i : i + 1] for i in (r - 1, r, r + 1))
    usable = (support[:, r - 1 : r] > 0) & (support[:, r + 1 : r + 2] > 0)
    usable = usable & (c_0 >= c_m) & (c_0 >= c_p)
    return c_m, c_0, c_p, usable


def cost_interpolation(
    disparity: torch.Tensor, cost_volume: torch.Tensor, support: torch.Tensor, method: str = "parabola"
) -> torch.Tensor:
    r"""Sub-pixel disparity from the three ZNCC values around the peak.

    - ``parabola``: :math:`\delta = \frac{c_{-} - c_{+}}{2(c_{-} - 2c_0 + c_{+})}`
    - ``equiangular``: symmetric V through the peak,
      :math:`\delta = \frac{c_{+} - c_{-}}{2(c_0 - \min(c_{-}, c_{+}))}`
    - ``gaussian``: the parabola on :math:`\log((1 + c)/2)`

    Args:
        disparity: integer raw disparity :math:`d_{raw}`.
        cost_volume: truncated volume :math:`V^t` (ZNCC, higher is better) centred on it.
        support: :math:`\chi` of the same shape.
        method: ``"parabola"``, ``"equiangular"`` or ``"gaussian"``.

    Raises:
        ValueError: if a shape is wrong (the disparity's B, H, W must be the volume's: nothing
            is broadcast), the volume has an even or too small number of channels, or
            ``method`` is unknown.
        TypeError: if a tensor is missing or ``cost_volume`` is not floating point.

    Shape:
        - disparity: :math:`(B, 1, H, W)`
        - cost_volume, support: :math:`(B, 2r+1, H, W)`
        - Output: :math:`(B, 1, H, W)`

    Example:
        >>> volume = torch.tensor([0.0, 0.5, 1.0, 0.7, 0.0]).view(1, 5, 1, 1)
        >>> d = cost_interpolation(torch.full((1, 1, 1, 1), 10.0), volume, torch.ones_like(volume))
        >>> round(float(d), 4)
        10.125
    """
    check_shape(disparity, "disparity", ["B", "1", "H", "W"])
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    c_m, c_0, c_p, usable = _three_taps(cost_volume, support)
    if disparity.shape[0] != cost_volume.shape[0] or disparity.shape[-2:] != cost_volume.shape[-2:]:
        raise ValueError(
            f"disparity {tuple(disparity.shape)} must match the cost volume's B, H, W {tuple(cost_volume.shape)}"
        )
    if method == "gaussian":
        c_m, c_0, c_p = (torch.log(((1.0 + c) * 0.5).clamp_min(1e-6)) for c in (c_m, c_0, c_p))
    if method == "equiangular":
        denom = 2.0 * (c_0 - torch.minimum(c_m, c_p))
        num = c_p - c_m
    else:
        denom = 2.0 * (c_m - 2.0 * c_0 + c_p)
        num = c_m - c_p
    usable = usable & (denom.abs() > 1e-12)
    offset = torch.where(usable, num / torch.where(usable, denom, torch.ones_like(denom)), torch.zeros_like(num))
    return disparity + offset.clamp(-0.5, 0.5)


def _patches(image: torch.Tensor, window: int) -> torch.Tensor:
    b, c, h, w = image.shape
    pad = window // 2
    return F.unfold(F.pad(image, (pad, pad, pad, pad), mode="replicate"), window).view(b, c * window * window, h, w)


def image_interpolation(
    left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, window: int = 7, max_disparity: int | None = None
) -> torch.Tensor:
    r"""ZNCC image interpolation: the best blend of two neighbouring right windows.

    For the left window :math:`a` and right windows :math:`t_0` (at ``d``) and :math:`t_s`
    (at ``d + s``, ``s = +-1``) it maximises
    :math:`\mathrm{ZNCC}(a, (1 - \alpha) t_0 + \alpha t_s)` over :math:`\alpha \in [0, 1]` in
    closed form, keeps the better side and returns :math:`d + s \alpha`. Windows are
    replicate-padded at the borders.

    Args:
        left: reference image.
        right: other view.
        disparity: integer raw disparity.
        window: odd window side.
        max_disparity: neighbours above it are not used (default: no bound); an integer ``>= 0``.

    Raises:
        ValueError: if a shape is wrong (the disparity's B, H, W must be the images'), the
            images are not finite, ``window`` is not a positive odd integer or
            ``max_disparity`` is negative.
        TypeError: if an input is not a floating-point tensor or a setting not an integer.

    Shape:
        - left, right: :math:`(B, C, H, W)`
        - disparity, output: :math:`(B, 1, H, W)`

    Example:
        >>> row = torch.rand(1, 1, 1, 72).repeat(1, 1, 9, 1)
        >>> right = row[..., 8:60]
        >>> left = 0.5 * (row[..., 4:56] + row[..., 3:55])   # the blend of right(x-4) and right(x-5)
        >>> d = image_interpolation(left, right, torch.full((1, 1, 9, 52), 4.0), window=5)
        >>> abs(float(d[0, 0, 4, 30]) - 4.5) < 0.05
        True
    """
    check_pair_and_disparity(left, right, disparity)
    check_odd(window, "window")
    if max_disparity is not None:
        check_finite_number(max_disparity, "max_disparity", minimum=0, integer=True)
    width = left.shape[-1]
    a = _patches(center_images(left), window)
    r_patches = _patches(center_images(right), window)
    a = a - a.mean(1, keepdim=True)
    d0 = disparity.round().long()

    def right_window(d: torch.Tensor) -> torch.Tensor:
        cols = (torch.arange(width, device=left.device).view(1, 1, 1, -1) - d).clamp(0, width - 1)
        t = torch.gather(r_patches, 3, cols.expand(-1, r_patches.shape[1], -1, -1))
        return t - t.mean(1, keepdim=True)

    u = right_window(d0)
    best_offset = torch.zeros_like(disparity)
    best_score = torch.full_like(disparity, -2.0)
    for side in (-1, 1):
        ds = d0 + side
        v = right_window(ds) - u
        q, p = (a * u).sum(1, keepdim=True), (a * v).sum(1, keepdim=True)
        big_a, big_b, big_c = (u * u).sum(1, keepdim=True), (u * v).sum(1, keepdim=True), (v * v).sum(1, keepdim=True)
        denom = q * big_c - p * big_b
        alpha = torch.where(
            denom.abs() > 1e-12,
            (p * big_a - q * big_b) / torch.where(denom.abs() > 1e-12, denom, torch.ones_like(denom)),
            torch.zeros_like(denom),
        )
        alpha = alpha.clamp(0.0, 1.0)
        norm = (big_a + 2 * alpha * big_b + alpha * alpha * big_c).clamp_min(1e-12).sqrt()
        score = (q + alpha * p) / (norm * (a * a).sum(1, keepdim=True).clamp_min(1e-12).sqrt())
        ok = ds >= 0
        if max_disparity is not None:
            ok = ok & (ds <= max_disparity)
        better = ok & (score > best_score)
        best_score = torch.where(better, score, best_score)
        best_offset = torch.where(better, side * alpha, best_offset)
    return disparity + best_offset
