"""Fast context aggregation (Section 3.2.1): an hourglass whose inner levels are bypassed."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from kstereo.core.checks import check_finite_number, check_float_tensor, check_odd, check_shape
from kstereo.layers.padding import replicate_pad2d

__all__ = ["FastContextAggregation", "min_max_avg_pool", "upsample_level", "upsample_level_into", "upsampling_phases"]


def min_max_avg_pool(x: torch.Tensor, window: int) -> torch.Tensor:
    """Max, average and min pooling over ``window x window`` blocks, concatenated.

    The three statistics give a rough distribution of the features in each block. Blocks
    at the right and bottom borders are partial (``ceil_mode``), so any H and W work.

    Shape:
        - Input: :math:`(B, C, H, W)`
        - Output: :math:`(B, 3C, \\lceil H / w \\rceil, \\lceil W / w \\rceil)`

    Example:
        >>> min_max_avg_pool(torch.arange(4.0).view(1, 1, 1, 4), 2).flatten().tolist()
        [1.0, 3.0, 0.5, 2.5, 0.0, 2.0]
    """
    check_shape(x, "x", ["B", "C", "H", "W"])
    check_float_tensor(x, "x")
    check_finite_number(window, "window", minimum=1, integer=True)
    high = F.max_pool2d(x, window, ceil_mode=True)
    low = -F.max_pool2d(-x, window, ceil_mode=True)
    # avg_pool2d with ceil_mode averages partial blocks over their in-image pixels only.
    mean = F.avg_pool2d(x, window, ceil_mode=True, count_include_pad=False)
    return torch.cat([high, mean, low], 1)


def upsample_level(pooled: torch.Tensor, window: int) -> torch.Tensor:
    r"""Bilinear upsampling of a pooled level by exactly ``window`` (crop the result to the frame).

    An exact factor makes a pixel's sampling position depend on its own coordinate only,
    never on the image size, so tiles and bands reproduce the full frame.

    Shape:
        - Input: :math:`(B, C, h, w)`
        - Output: :math:`(B, C, h \cdot window, w \cdot window)`

    Example:
        >>> upsample_level(torch.arange(2.0).view(1, 1, 1, 2), 2).flatten().tolist()
        [0.0, 0.25, 0.75, 1.0, 0.0, 0.25, 0.75, 1.0]
    """
    return F.interpolate(
        pooled, scale_factor=float(window), mode="bilinear", align_corners=False, recompute_scale_factor=False
    )


def upsampling_phases(window: int) -> list[tuple[int, float]]:
    """Per output phase ``k`` (position modulo ``window``) of :func:`upsample_level`: the offset
    of its first source sample in the source padded by one edge sample on each side, and the
    weight of the second.

    Example:
        >>> upsampling_phases(2)
        [(0, 0.75), (1, 0.25)]
    """
    sources = [(k + 0.5) / window - 0.5 for k in range(window)]  # relative to the phase's cell
    return [(0, 1.0 + s) if s < 0 else (1, s) for s in sources]


def upsample_level_into(pooled: torch.Tensor, window: int, top: int, out: torch.Tensor) -> None:
    r"""Rows ``top:top + R`` of :func:`upsample_level` of a channels-last level, written into ``out``.

    The same numbers as :func:`upsample_level` to float rounding. Each output phase (the
    position modulo ``window``) is one ``lerp`` of two shifted slices of the source with its
    edges replicated: vertically on the coarse width, then horizontally straight into ``out``,
    which may be a strided view (a channel slice of a larger channels-last buffer). For
    inference: ``lerp`` into ``out`` has no gradient. It saves ``F.interpolate``'s full output and
    the copy into the buffer at the refiner's factors (2 to 8); at 16 the per-phase calls cost
    more than they save (``docs/results/implementation_timings.md``).

    Args:
        pooled: the level's rows, channels last.
        window: the upsampling factor (the level's pool window).
        top: the first output row, counted from the upsampling of ``pooled``'s first row.
        out: where the rows go.

    Shape:
        - pooled: :math:`(B, h, w, C)`
        - out: :math:`(B, R, W, C)` with :math:`top + R \le h \cdot window` and :math:`W \le w \cdot window`

    Example:
        >>> pooled = torch.rand(1, 3, 4, 2)
        >>> out = torch.empty(1, 4, 8, 2)
        >>> upsample_level_into(pooled, 2, 1, out)
        >>> want = upsample_level(pooled.permute(0, 3, 1, 2), 2)[..., 1:5, :].permute(0, 2, 3, 1)
        >>> torch.allclose(out, want, atol=1e-6)
        True
    """
    check_shape(pooled, "pooled", ["B", "h", "w", "C"])
    check_float_tensor(pooled, "pooled")
    check_finite_number(window, "window", minimum=1, integer=True)
    check_finite_number(top, "top", minimum=0, integer=True)
    batch, height, width, channels = pooled.shape
    if out.dim() != 4 or out.shape[0] != batch or out.shape[3] != channels or out.dtype != pooled.dtype:
        raise ValueError(
            f"out must be (B, R, W, C) = ({batch}, R, W, {channels}) of {pooled.dtype}, "
            f"got {tuple(out.shape)} of {out.dtype}"
        )
    rows, out_width = out.shape[1], out.shape[2]
    if top + rows > height * window or out_width > width * window:
        raise ValueError(
            f"rows {top}..{top + rows} and width {out_width} must lie inside the upsampled "
            f"{height * window}x{width * window}"
        )
    phases = upsampling_phases(window)
    padded = torch.cat([pooled[:, :1], pooled, pooled[:, -1:]], 1)
    vertical = pooled.new_empty(batch, height, window, width + 2, channels)
    for k, (o, t) in enumerate(phases):
        torch.lerp(padded[:, o : o + height], padded[:, o + 1 : o + 1 + height], t, out=vertical[:, :, k, 1:-1])
    vertical = vertical.view(batch, height * window, width + 2, channels)[:, top : top + rows]
    vertical[:, :, 0], vertical[:, :, -1] = vertical[:, :, 1], vertical[:, :, -2]
    for k, (o, t) in enumerate(phases):
        n = len(range(k, out_width, window))
        if n:
            torch.lerp(vertical[:, :, o : o + n], vertical[:, :, o + 1 : o + 1 + n], t, out=out[:, :, k::window])


class FastContextAggregation(nn.Module):
    r"""Multi-level pooled context, upsampled straight back and concatenated with the input.

    For each pool window :math:`w_l` (2, 4, 8, ... by default) the input is max-, average-
    and min-pooled, one convolution maps the :math:`3C` statistics to ``level_channels``,
    and the result is upsampled (bilinear) to full resolution. The output is the input
    followed by every level: the hourglass bypass without its inner layers.

    Args:
        in_channels: input channels :math:`C`.
        level_channels: output channels of each level's convolution.
        windows: pool window of each level.
        kernel_size: odd size of each level's convolution (on the pooled grid), with the
            pooled grid's edge replicated (:func:`~kstereo.layers.replicate_pad2d`: the same
            values as ``padding_mode="replicate"``, and a backward that compiles).

    Shape:
        - Input: :math:`(B, C, H, W)`
        - Output: :math:`(B, C + L \cdot \text{level_channels}, H, W)`

    Example:
        >>> layer = FastContextAggregation(8, level_channels=4, windows=(2, 4, 8))
        >>> layer(torch.rand(1, 8, 37, 51)).shape
        torch.Size([1, 20, 37, 51])
    """

    def __init__(
        self,
        in_channels: int,
        level_channels: int = 8,
        windows: Sequence[int] = (2, 4, 8, 16),
        kernel_size: int = 3,
    ) -> None:
        super().__init__()
        check_finite_number(in_channels, "in_channels", minimum=1, integer=True)
        check_finite_number(level_channels, "level_channels", minimum=1, integer=True)
        check_odd(kernel_size, "kernel_size")
        windows = tuple(windows)
        if not windows:
            raise ValueError("windows must name at least one pool window")
        for w in windows:
            check_finite_number(w, "each pool window", minimum=1, integer=True)
        self.in_channels = in_channels
        self.windows = windows
        self.padding = kernel_size // 2
        self.level_convs = nn.ModuleList(nn.Conv2d(3 * in_channels, level_channels, kernel_size) for _ in windows)
        self.out_channels = in_channels + len(windows) * level_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        check_shape(x, "x", ["B", str(self.in_channels), "H", "W"])
        check_float_tensor(x, "x")
        height, width = x.shape[-2:]
        levels = [x]
        for window, conv in zip(self.windows, self.level_convs, strict=True):
            pooled = min_max_avg_pool(x, window)
            if self.padding:
                pooled = replicate_pad2d(pooled, self.padding)
            levels.append(upsample_level(conv(pooled), window)[..., :height, :width])
        return torch.cat(levels, 1)

    @property
    def alignment(self) -> int:
        """The largest pool window: crops that start on multiples of it see the same blocks."""
        return max(self.windows)

    def check_aligned(self, size: int, name: str) -> None:
        """Reject a tile or band ``size`` that is not a positive multiple of :attr:`alignment`."""
        if isinstance(size, bool) or not isinstance(size, int) or size < self.alignment or size % self.alignment:
            raise ValueError(
                f"{name} must be a positive multiple of {self.alignment} (the largest pool window), got {size}"
            )

    def extra_repr(self) -> str:
        return f"windows={self.windows}"
