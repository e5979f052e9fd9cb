"""Zero-mean normalised cross-correlation (ZNCC) cost volumes.

By default the left image is the reference: entry ``d`` of the volume at pixel ``(y, x)``
compares the left window centred at ``x`` with the right window centred at ``x - d``. All
channels of a window form one vector (or, with ``groups``, all channels of one group), so the
layer works as well on learned features as on images.

Windows that leave the other image are evaluated on the part that lies inside both images
and flagged as not valid (a window wholly outside gives 0); windows without variance give 0
and are flagged too. The result is always finite and in ``[-1, 1]``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from kstereo.core.checks import check_finite_number, check_float_tensor, check_odd, check_same_shape, check_shape
from kstereo.matching._zncc_grouped import grouped_volume, padded_box_sum, zncc_from_sums

__all__ = ["ZNCCCostVolume", "zncc_cost_volume", "check_stereo_pair"]

#: Default floor on the product of the two window variances, below which a window pair is
#: treated as textureless.
DEFAULT_EPS = 1e-8


def check_stereo_pair(left: torch.Tensor, right: torch.Tensor) -> None:
    """Validate a rectified pair: same ``(B, C, H, W)`` shape, floating point, finite."""
    _check_pair_layout(left, right)
    with torch.no_grad():  # a check, not part of any graph
        # the extremes carry any NaN or inf: one reduction an image, no full boolean map of each
        finite = bool(torch.stack([*torch.aminmax(left), *torch.aminmax(right)]).isfinite().all())
    if not finite:
        raise ValueError("left and right must hold finite values; found NaN or inf pixels")


def check_pair_and_disparity(left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor) -> None:
    """Validate a rectified pair (:func:`check_stereo_pair`) and a :math:`(B, 1, H, W)` disparity
    map on its pixel grid.

    Example:
        >>> pair = torch.rand(1, 1, 8, 12)
        >>> check_pair_and_disparity(pair, pair, torch.zeros(1, 1, 8, 12))
        >>> check_pair_and_disparity(pair, pair, torch.zeros(1, 1, 8, 10))
        Traceback (most recent call last):
        ...
        ValueError: disparity (1, 1, 8, 10) must match the images' B, H, W (1, 1, 8, 12)
    """
    check_stereo_pair(left, right)
    check_shape(disparity, "disparity", ["B", "1", "H", "W"])
    if disparity.shape[0] != left.shape[0] or disparity.shape[-2:] != left.shape[-2:]:
        raise ValueError(f"disparity {tuple(disparity.shape)} must match the images' B, H, W {tuple(left.shape)}")


def _check_pair_layout(left: torch.Tensor, right: torch.Tensor) -> None:
    """The checks of :func:`check_stereo_pair` that read shapes and dtypes only."""
    check_shape(left, "left", ["B", "C", "H", "W"])
    check_shape(right, "right", ["B", "C", "H", "W"])
    check_same_shape(left, right, "left", "right")
    check_float_tensor(left, "left")
    check_float_tensor(right, "right")
    if left.numel() == 0:  # an empty batch too: nothing to match, and no extremes to check
        raise ValueError(f"left and right must not be empty, got shape {tuple(left.shape)}")
    if left.device != right.device:
        raise ValueError(f"left and right must be on the same device, got {left.device} and {right.device}")


def check_zncc_settings(max_disparity: int, window: int, width: int) -> None:
    """Validate a matcher's search settings against the image width.

    Args:
        max_disparity: largest disparity searched, an integer ``>= 0``.
        window: side of the correlation window, odd.
        width: the image width; ``max_disparity`` must be smaller.

    Raises:
        ValueError: if a setting is out of range.
    """
    check_finite_number(max_disparity, "max_disparity", minimum=0, integer=True)
    check_odd(window, "window")
    if max_disparity >= width:
        raise ValueError(f"max_disparity must be smaller than the image width {width}, got {max_disparity}")


def center_images(image: torch.Tensor) -> torch.Tensor:
    """Remove each image's global mean (over channels, rows and columns).

    ZNCC is bias invariant, so the scores do not change, and the centred images keep the
    window statistics ``E[x^2] - E[x]^2`` accurate in float32.

    Args:
        image: a batch of images, :math:`(B, C, H, W)`.

    Returns:
        The centred batch, same shape.
    """
    return image - image.mean(dim=(1, 2, 3), keepdim=True)


def _shift_stack(x: torch.Tensor, ds: torch.Tensor) -> torch.Tensor:
    """Stack ``x`` shifted right by each disparity in ``ds`` (zeros enter on the left)."""
    d_max = int(ds.max())
    padded = F.pad(x, (d_max, 0))
    width = x.shape[-1]
    return torch.stack([padded[..., d_max - int(d) : d_max - int(d) + width] for d in ds], 1)


_REFERENCES = ("left", "right")
_LOW_PRECISION = (torch.float16, torch.bfloat16)


def _check_volume_settings(
    min_disparity: int, max_disparity: int, window: int, eps: float, chunk: int, groups: int | None, reference: str
) -> None:
    check_finite_number(min_disparity, "min_disparity", integer=True)
    check_finite_number(max_disparity, "max_disparity", integer=True)
    if max_disparity < min_disparity:
        raise ValueError(
            f"max_disparity must be >= {min_disparity}, got {max_disparity} "
            f"(min_disparity={min_disparity}: the volume has max_disparity - min_disparity + 1 entries)"
        )
    check_odd(window, "window")
    check_finite_number(eps, "eps", minimum=0.0, strict=True)
    check_finite_number(chunk, "chunk", minimum=1, integer=True)
    if groups is not None:
        check_finite_number(groups, "groups", minimum=1, integer=True)
    if reference not in _REFERENCES:
        raise ValueError(f'reference must be "left" or "right", got {reference!r}')


def _group_center(x: torch.Tensor, groups: int | None) -> torch.Tensor:
    """Centred ``(B, G, C / G, H, W)`` stack; each group loses its own mean (ZNCC is blind to it)."""
    if groups is None:
        return center_images(x).unsqueeze(1)
    b, c, h, w = x.shape
    x = x.reshape(b, groups, c // groups, h, w)
    return x - x.mean(dim=(2, 3, 4), keepdim=True)


def _window_stacks(
    left: torch.Tensor, right: torch.Tensor, groups: int | None, reference: str
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reference first, mirrored for ``reference="right"``, centred in float32 at least."""
    # Half precision loses the window statistics: E[x^2] - E[x]^2 cancels on features with
    # offsets, so float16/bfloat16 are upcast before centring (returned in their own dtype).
    dtype = torch.float32 if left.dtype in _LOW_PRECISION else left.dtype
    if reference == "right":
        # V_R(d, x) compares right(x) with left(x + d): the left-referenced volume of the mirrored pair
        left, right = right.flip(-1), left.flip(-1)
    return _group_center(left.to(dtype), groups), _group_center(right.to(dtype), groups)


def zncc_cost_volume(
    left: torch.Tensor,
    right: torch.Tensor,
    max_disparity: int,
    window: int = 7,
    eps: float = DEFAULT_EPS,
    return_valid: bool = False,
    chunk: int = 16,
    *,
    min_disparity: int = 0,
    groups: int | None = None,
    reference: str = "left",
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    r"""ZNCC cost volume of a rectified pair for disparities ``min_disparity..max_disparity``.

    .. math::
        V(d, y, x) = \frac{\operatorname{cov}(W_L(y, x), W_R(y, x - d))}
                          {\sigma(W_L(y, x))\,\sigma(W_R(y, x - d))}

    With ``reference="right"`` the roles swap: :math:`W_R(y, x)` against :math:`W_L(y, x + d)`.
    With ``groups=G`` the ``C`` channels split into ``G`` consecutive groups of ``C / G``, and
    each group's windows are correlated on their own (group-wise correlation, as in GwcNet).

    The disparity range may reach or pass the width: entries whose window lies wholly outside
    the other image are 0, partial ones are evaluated on the overlap, and both are flagged
    invalid. Float16 and bfloat16 inputs are computed in float32 and returned in their dtype.
    The backward recomputes one chunk of disparities at a time instead of keeping the
    intermediate products: autograd holds the two centred inputs only.

    Args:
        left: left image or feature map.
        right: the other view, same shape.
        max_disparity: largest disparity evaluated (inclusive), any integer ``>= min_disparity``.
        window: odd side of the square correlation window.
        eps: floor on the product of the window variances; below it the pair counts as
            textureless, gives 0 and is flagged.
        return_valid: also return the validity mask.
        chunk: disparities evaluated at once, forward and backward (memory against speed),
            an integer ``>= 1``.
        min_disparity: smallest disparity evaluated (inclusive); may be negative.
        groups: number of channel groups (must divide ``C``), or ``None`` for one window
            vector over all channels and no group dimension in the output.
        reference: ``"left"`` or ``"right"``: the view whose pixel grid the volume lives on.

    Returns:
        The volume, and with ``return_valid`` a bool mask that is ``True`` where the whole
        window lies in both images and both windows have texture.

    Shape:
        - left, right: :math:`(B, C, H, W)`
        - output: :math:`(B, D, H, W)`, or :math:`(B, G, D, H, W)` with ``groups``, where
          :math:`D = \text{max_disparity} - \text{min_disparity} + 1` and entry ``i`` is
          disparity ``min_disparity + i``

    Example:
        >>> left = torch.rand(1, 1, 16, 24)
        >>> right = torch.roll(left, -3, dims=-1)   # true disparity: 3 px
        >>> volume = zncc_cost_volume(left, right, max_disparity=8, window=5)
        >>> volume.shape
        torch.Size([1, 9, 16, 24])
        >>> int(volume[0, :, 8, 12].argmax())
        3
        >>> features = torch.rand(2, 8, 16, 24)
        >>> zncc_cost_volume(features, features, 30, 5, min_disparity=-2, groups=4).shape
        torch.Size([2, 4, 33, 16, 24])
        >>> on_right = zncc_cost_volume(left, right, 8, 5, reference="right")
        >>> int(on_right[0, :, 8, 9].argmax())
        3
    """
    if torch.compiler.is_compiling():
        _check_pair_layout(left, right)  # the finiteness check would branch on tensor values
    else:
        check_stereo_pair(left, right)
    _check_volume_settings(min_disparity, max_disparity, window, eps, chunk, groups, reference)
    if groups is not None and left.shape[1] % groups:
        raise ValueError(f"groups={groups} must divide the {left.shape[1]} channels of left and right")
    a, b = _window_stacks(left, right, groups, reference)
    volume, valid = grouped_volume(a, b, range(min_disparity, max_disparity + 1), window, eps, chunk)
    if reference == "right":
        volume, valid = volume.flip(-1), valid.flip(-1)
    if groups is None:
        volume, valid = volume[:, 0], valid[:, 0]
    volume = volume.to(left.dtype)
    return (volume, valid) if return_valid else volume


def zncc_volume_unchecked(
    left: torch.Tensor, right: torch.Tensor, max_disparity: int, window: int, eps: float, chunk: int = 16
) -> tuple[torch.Tensor, torch.Tensor]:
    """The ZNCC volume of disparities ``0..max_disparity`` without input checks.

    Args:
        left, right: images already centred (:func:`center_images`), :math:`(B, C, H, W)`.
        max_disparity: largest disparity (inclusive); it may exceed the width.
        window: odd side of the correlation window.
        eps: textureless floor on the product of the window variances.
        chunk: disparities evaluated at once.

    Returns:
        The volume and its validity mask, both :math:`(B, D + 1, H, W)`.
    """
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
        sums = [padded_box_sum(q, window) for q in (mask * channels, l_sum * mask, r_sum_d, l_sq * mask, r_sq_d, lr)]
        zncc, textured = zncc_from_sums(*sums, eps=eps)
        volumes.append(zncc)
        valids.append(textured & (sums[0] >= full - 0.5))
    return torch.cat(volumes, 1), torch.cat(valids, 1)


class ZNCCCostVolume(nn.Module):
    r"""Module form of :func:`zncc_cost_volume`.

    Args:
        max_disparity: largest disparity evaluated (inclusive).
        window: odd side of the correlation window.
        eps: textureless floor on the product of window variances (``> 0``).
        min_disparity: smallest disparity evaluated (inclusive).
        groups: channel groups (group-wise correlation), or ``None``.
        reference: ``"left"`` or ``"right"``.
        chunk: disparities evaluated at once.

    All settings are checked here, not first on the first call.

    Shape:
        - Input: two tensors :math:`(B, C, H, W)`
        - Output: :math:`(B, D, H, W)`, or :math:`(B, G, D, H, W)` with ``groups``;
          :math:`D = \text{max_disparity} - \text{min_disparity} + 1`

    Example:
        >>> layer = ZNCCCostVolume(max_disparity=4, window=3)
        >>> layer(torch.rand(2, 8, 10, 12), torch.rand(2, 8, 10, 12)).shape
        torch.Size([2, 5, 10, 12])
        >>> ZNCCCostVolume(24, 3, min_disparity=1, groups=2)(torch.rand(1, 8, 6, 12), torch.rand(1, 8, 6, 12)).shape
        torch.Size([1, 2, 24, 6, 12])
    """

    def __init__(
        self,
        max_disparity: int,
        window: int = 7,
        eps: float = DEFAULT_EPS,
        *,
        min_disparity: int = 0,
        groups: int | None = None,
        reference: str = "left",
        chunk: int = 16,
    ) -> None:
        super().__init__()
        _check_volume_settings(min_disparity, max_disparity, window, eps, chunk, groups, reference)
        self.max_disparity, self.min_disparity = max_disparity, min_disparity
        self.window, self.eps, self.chunk = window, eps, chunk
        self.groups, self.reference = groups, reference

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        return zncc_cost_volume(
            left,
            right,
            self.max_disparity,
            self.window,
            self.eps,
            chunk=self.chunk,
            min_disparity=self.min_disparity,
            groups=self.groups,
            reference=self.reference,
        )

    def extra_repr(self) -> str:
        extra = f"max_disparity={self.max_disparity}, window={self.window}"
        if self.min_disparity:
            extra += f", min_disparity={self.min_disparity}"
        if self.groups is not None:
            extra += f", groups={self.groups}"
        return extra + (f", reference={self.reference!r}" if self.reference != "left" else "")
