"""Truncation of a full cost volume around a raw disparity (eqs. 1-2 of the paper)."""

from __future__ import annotations

import torch
from torch import nn

from kstereo.core.checks import check_finite_number, check_float_tensor, check_shape

__all__ = ["CostVolumeTruncate", "cost_volume_truncate"]


def cost_volume_truncate(
    volume: torch.Tensor, disparity: torch.Tensor, radius: int
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Cut the volume to ``2 * radius + 1`` entries centred on an integer disparity.

    .. math::
        V^t_k = \begin{cases} V(d_{raw} + k) & d_{raw} + k \in [0, d_{max}] \\ 0 & \text{otherwise}\end{cases}
        \qquad \chi_k = [d_{raw} + k \in [0, d_{max}]]

    with :math:`d_{max} = D - 1` for a volume of ``D`` disparities.

    Args:
        volume: full cost volume, entry ``d`` for disparity ``d``.
        disparity: integer-valued raw disparity (float or integer dtype); it is rounded.
        radius: half-width of the kept band.

    Returns:
        ``(truncated, support)``, both :math:`(B, 2r+1, H, W)`; ``support`` has the volume's dtype.

    Shape:
        - volume: :math:`(B, D, H, W)`
        - disparity: :math:`(B, 1, H, W)`
        - outputs: :math:`(B, 2r + 1, H, W)`

    Example:
        >>> volume = torch.arange(5.0).view(1, 5, 1, 1)
        >>> truncated, support = cost_volume_truncate(volume, torch.tensor([[[[4.0]]]]), radius=1)
        >>> truncated.flatten().tolist(), support.flatten().tolist()
        ([3.0, 4.0, 0.0], [1.0, 1.0, 0.0])
    """
    check_shape(volume, "volume", ["B", "D", "H", "W"])
    check_shape(disparity, "disparity", ["B", "1", "H", "W"])
    check_float_tensor(volume, "volume")
    check_finite_number(radius, "radius", minimum=0, integer=True)
    if volume.shape[0] != disparity.shape[0] or volume.shape[-2:] != disparity.shape[-2:]:
        raise ValueError(f"volume {tuple(volume.shape)} and disparity {tuple(disparity.shape)} must share B, H and W")
    # a data-dependent branch: skipped while compiling (fullgraph), checked in eager mode
    if torch.is_floating_point(disparity) and not torch.compiler.is_compiling() and not torch.isfinite(disparity).all():
        raise ValueError("disparity must be finite; mark missing values with a separate mask")
    num = volume.shape[1]
    offsets = torch.arange(-radius, radius + 1, device=volume.device).view(1, -1, 1, 1)
    index = disparity.round().long() + offsets
    support = (index >= 0) & (index < num)
    gathered = torch.gather(volume, 1, index.clamp(0, num - 1))
    truncated = torch.where(support, gathered, torch.zeros_like(gathered))
    return truncated, support.to(volume.dtype)


class CostVolumeTruncate(nn.Module):
    r"""Module form of :func:`cost_volume_truncate`.

    Args:
        radius: half-width of the kept band; the output has ``2 * radius + 1`` channels.

    Shape:
        - Input: volume :math:`(B, D, H, W)`, disparity :math:`(B, 1, H, W)`
        - Output: two tensors :math:`(B, 2r + 1, H, W)`

    Example:
        >>> layer = CostVolumeTruncate(radius=2)
        >>> v_t, chi = layer(torch.rand(1, 10, 4, 5), torch.randint(0, 10, (1, 1, 4, 5)).float())
        >>> v_t.shape, chi.shape
        (torch.Size([1, 5, 4, 5]), torch.Size([1, 5, 4, 5]))
    """

    def __init__(self, radius: int) -> None:
        super().__init__()
        check_finite_number(radius, "radius", minimum=0, integer=True)
        self.radius = radius

    def forward(self, volume: torch.Tensor, disparity: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return cost_volume_truncate(volume, disparity, self.radius)

    def extra_repr(self) -> str:
        return f"radius={self.radius}"
