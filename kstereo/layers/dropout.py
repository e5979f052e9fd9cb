"""Monte-Carlo dropout: stochastic in training and in MC prediction, flattened otherwise."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from kstereo.core.checks import check_finite_number, check_float_tensor

__all__ = ["MCDropout", "mc_dropout"]


def _check_p(p: object) -> None:
    """The one check of the drop probability, shared by the function and the module.

    A non-number (``str``, ``bool``, ``None``) is a ``TypeError`` naming its type; any number
    outside ``[0, 1)``, NaN included, a ``ValueError``.
    """
    if isinstance(p, bool) or not isinstance(p, (int, float)):
        raise TypeError(f"p must be a number, got {type(p).__name__}")
    if not 0.0 <= p < 1.0:  # False for NaN too
        raise ValueError(f"dropout probability p must be in [0, 1), got {p}")


def mc_dropout(x: torch.Tensor, p: float = 0.1, active: bool = True) -> torch.Tensor:
    """Channel-wise-independent dropout that can stay on outside training.

    When ``active`` is false the layer is flattened: the identity, which is the expectation of
    inverted dropout, so a single pass estimates the mean prediction.

    Args:
        x: input features.
        p: drop probability in ``[0, 1)``.
        active: sample a mask (training, Monte-Carlo passes) or pass through.

    Raises:
        TypeError: if ``x`` is not floating point or ``p`` is not a number.
        ValueError: if ``p`` is not in ``[0, 1)``.

    Shape:
        - Input: :math:`(*)`
        - Output: :math:`(*)`

    Example:
        >>> x = torch.ones(1, 4, 2, 2)
        >>> torch.equal(mc_dropout(x, 0.5, active=False), x)
        True
    """
    check_float_tensor(x, "x")
    _check_p(p)
    if not active or p == 0.0:
        return x  # flattened: no Dropout node at all in traced or exported graphs
    return F.dropout(x, p, training=True)


class MCDropout(nn.Module):
    """Module form of :func:`mc_dropout`.

    Active while the module is training or while :attr:`mc` is ``True`` (set it through
    :func:`kstereo.models.mc_mode` or directly for Monte-Carlo prediction).

    Args:
        p: drop probability.

    Shape:
        - Input: :math:`(*)`
        - Output: :math:`(*)`

    Example:
        >>> layer = MCDropout(0.2).eval()
        >>> x = torch.ones(8)
        >>> torch.equal(layer(x), x)
        True
        >>> layer.mc = True
        >>> bool((layer(torch.ones(1000)) == 0).any())
        True
    """

    def __init__(self, p: float = 0.1) -> None:
        super().__init__()
        check_finite_number(p, "p", minimum=0.0)  # names NaN and negatives the way every setting does
        _check_p(p)
        self.p = float(p)
        self.mc = False

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return mc_dropout(x, self.p, active=self.training or self.mc)

    def extra_repr(self) -> str:
        return f"p={self.p}"
