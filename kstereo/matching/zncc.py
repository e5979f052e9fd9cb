"""Zero-mean normalised cross-correlation (ZNCC) cost volumes.

The left image is the reference: entry ``d`` of the volume at pixel ``(y, x)`` compares the
left window centred at ``x`` with the right window centred at ``x - d``. All channels of a
window form one vector, so the layer works as well on learned features as on images.

Windows that leave either image are evaluated on the part that lies inside both images and
flagged as not valid; windows without variance give 0 and are flagged too. The result is
always finite and in ``[-1, 1]``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from kstereo.core.checks import check_finite_number, check_float_tensor, check_odd, check_same_shape, check_shape

__all__ = ["ZNCCCostVolume", "zncc_cost_volume", "check_stereo_pair"]

#: Default floor on the product of the two window variances, below which a window pair is
#: treated as textureless.
DEFAULT_EPS = 1e-8


def check_stereo_pair(left: torch.Tensor, right: torch.Tensor) -> None:
    """Validate a rectified pair: same ``(B, C, H, W)`` shape, floating point, finite."""
    check_shape(left, "left", ["B", "C", "H", "W"])
    check_shape(right, "right", ["B", "C", "H", "W"])
    check_same_shape(left, right, "left", "right")
    check_float_tensor(left, "left")
    check_float_tensor(right, "right")
    if left.shape[-1] == 0 or left.shape[-2] == 0 or left.shape[1] == 0:
        raise ValueError(f"left and right must not be empty, got shape {tuple(left.shape)}")
    if not (torch.isfinite(left).all() and torch.isfinite(right).all()):
        raise ValueError("left and right must hold finite values; found NaN or inf pixels")


def _check_settings(max_disparity: int, window: int, width: int) -> None:
    check_finite_number(max_disparity, "max_disparity", minimum=0, integer=True)
    check_odd(window, "window")
    if max_disparity >= width:
        raise ValueError(f"max_disparity must be smaller than the image width {width}, got {max_disparity}")


def _center(image: torch.Tensor) -> torch.Tensor:
    # ZNCC is bias invariant; removing the global mean keeps E[x^2] - E[x]^2 accurate in float32.
    return image - image.mean(dim=(1, 2, 3), keepdim=True)


def _box_sum(x: torch.Tensor, window: int) -> torch.Tensor:
    """Sum over a ``window x window`` neighbourhood with zeros outside the image."""
    # Separable: two 1-D passes cost 2w instead of w^2 operations per output.
    pad = window // 2
    x = F.avg_pool2d(x, (window, 1), stride=1, padding=(pad, 0), count_include_pad=True)
    x = F.avg_pool2d(x, (1, window), stride=1, padding=(0, pad), count_include_pad=True)
    return x * float(window * window)


def _shift_stack(x: torch.Tensor, ds: torch.Tensor) -> torch.Tensor:
    """Stack ``x`` shifted right by each disparity in ``ds`` (zeros enter on the left)."""
    d_max = int(ds.max())
    padded = F.pad(x, (d_max, 0))
    width = x.shape[-1]
    return torch.stack([padded[..., d_max - int(d) : d_max - int(d) + width] for d in ds], 1)


def _zncc_from_sums(
    count: torch.Tensor,
    s_l: torch.Tensor,
    s_r: torch.Tensor,
    s_ll: torch.Tensor,
    s_rr: torch.Tensor,
    s_lr: torch.Tensor,
    eps: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    n = count.clamp_min(1.0)
    mean_l, mean_r = s_l / n, s_r / n
    var_l = (s_ll / n - mean_l * mean_l).clamp_min(0.0)
    var_r = (s_rr / n - mean_r * mean_r).clamp_min(0.0)
    cov = s_lr / n - mean_l * mean_r
    var_prod = var_l * var_r
    textured = var_prod > eps
    zncc = cov / var_prod.clamp_min(eps).sqrt()
    zncc = torch.where(textured & (count > 0), zncc, torch.zeros_like(zncc))
    return zncc.clamp(-1.0, 1.0), textured


def zncc_cost_volume(
    left: torch.Tensor,
    right: torch.Tensor,
    max_disparity: int,
    window: int = 7,
    eps: float = DEFAULT_EPS,
    return_valid: bool = False,
    chunk: int = 16,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    r"""Full ZNCC cost volume of a rectified pair for disparities ``0..max_disparity``.

    .. math::
        V(d, y, x) = \frac{\operatorname{cov}(W_L(y, x), W_R(y, x - d))}
                          {\sigma(W_L(y, x))\,\sigma(W_R(y, x - d))}

    Args:
        left: reference image or feature map.
        right: the other view, same shape.
        max_disparity: largest disparity evaluated (inclusive); must be below the width.
        window: odd side of the square correlation window.
        eps: floor on the product of the window variances; below it the pair counts as
            textureless, gives 0 and is flagged.
        return_valid: also return the validity mask.
        chunk: disparities evaluated at once (memory against speed), an integer ``>= 1``.

    Returns:
        The volume, and with ``return_valid`` a bool mask that is ``True`` where the whole
        window lies in both images and both windows have texture.

    Shape:
        - left, right: :math:`(B, C, H, W)`
        - output: :math:`(B, D, H, W)` with :math:`D = \text{max_disparity} + 1`

    Example:
        >>> left = torch.rand(1, 1, 16, 24)
        >>> right = torch.roll(left, -3, dims=-1)   # true disparity: 3 px
        >>> volume = zncc_cost_volume(left, right, max_disparity=8, window=5)
        >>> volume.shape
        torch.Size([1, 9, 16, 24])
        >>> int(volume[0, :, 8, 12].argmax())
        3
    """
    check_stereo_pair(left, right)
    _check_settings(max_disparity, window, left.shape[-1])
    check_finite_number(eps, "eps", minimum=0.0, strict=True)
    check_finite_number(chunk, "chunk", minimum=1, integer=True)
    volume, valid = _zncc_volume(_center(left), _center(right), max_disparity, window, eps, chunk)
    return (volume, valid) if return_valid else volume


def _zncc_volume(
    left: torch.Tensor, right: torch.Tensor, max_disparity: int, window: int, eps: float, chunk: int = 16
) -> tuple[torch.Tensor, torch.Tensor]:
    """Unchecked volume of already centred images; disparities may exceed the width."""
    batch, channels, height, width = left.shape

    # Channel sums first: the window vector spans every channel.
    l_sum = left.sum(1, keepdim=True)
    l_sq = (left * left).sum(1, keepdim=True)
    r_sum = right.sum(1, keepdim=True)
    r_sq = (right * right).sum(1, keepdim=True)
    columns = torch.arange(width, device=left.device)

    volumes, valids = [], []
    full = float(window * window * channels)
    for start in range(0, max_disparity + 1, chunk):
        ds = torch.arange(start, min(start + chunk, max_disparity + 1), device=left.device)
        k = ds.numel()
        # Column mask: the right pixel x - d exists.
        mask = (columns[None, :] >= ds[:, None]).to(left.dtype)  # (k, W)
        mask = mask[None, :, None, :].expand(batch, k, height, width)
        shifted = _shift_stack(right, ds)  # (B, k, C, H, W): right(x - d), zero where x < d
        r_sum_d = _shift_stack(r_sum, ds)[:, :, 0]
        r_sq_d = _shift_stack(r_sq, ds)[:, :, 0]
        lr = (left[:, None] * shifted).sum(2)
        sums = [_box_sum(q, window) for q in (mask * channels, l_sum * mask, r_sum_d, l_sq * mask, r_sq_d, lr)]
        zncc, textured = _zncc_from_sums(*sums, eps=eps)
        volumes.append(zncc)
        valids.append(textured & (sums[0] >= full - 0.5))
    return torch.cat(volumes, 1), torch.cat(valids, 1)


class ZNCCCostVolume(nn.Module):
    r"""Module form of :func:`zncc_cost_volume`.

    Args:
        max_disparity: largest disparity evaluated (inclusive).
        window: odd side of the correlation window.
        eps: textureless floor on the product of window variances (``> 0``, checked here,
            not first on the first call).

    Shape:
        - Input: two tensors :math:`(B, C, H, W)`
        - Output: :math:`(B, \text{max_disparity} + 1, H, W)`

    Example:
        >>> layer = ZNCCCostVolume(max_disparity=4, window=3)
        >>> layer(torch.rand(2, 8, 10, 12), torch.rand(2, 8, 10, 12)).shape
        torch.Size([2, 5, 10, 12])
    """

    def __init__(self, max_disparity: int, window: int = 7, eps: float = DEFAULT_EPS) -> None:
        super().__init__()
        check_finite_number(max_disparity, "max_disparity", minimum=0, integer=True)
        check_odd(window, "window")
        check_finite_number(eps, "eps", minimum=0.0, strict=True)
        self.max_disparity = max_disparity
        self.window = window
        self.eps = eps

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        return zncc_cost_volume(left, right, self.max_disparity, self.window, self.eps)

    def extra_repr(self) -> str:
        return f"max_disparity={self.max_disparity}, window={self.window}"
