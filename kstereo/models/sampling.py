"""Monte-Carlo sampling of a Bayesian network: MC dropout and variational weights on or off.

:func:`mc_mode` keeps both stochastic in eval mode (Monte-Carlo passes);
:meth:`BayesianRefiner.predict <kstereo.models.BayesianRefiner.predict>` turns both to their
mean for its single deterministic pass.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from torch import nn

from kstereo.layers import MCDropout, VariationalConv1x1

__all__ = ["mc_mode"]


@contextlib.contextmanager
def stochastic_layers(model: nn.Module, sample: bool) -> Iterator[nn.Module]:
    """Set every MCDropout's ``mc`` to ``sample`` and every variational layer's ``mode`` to
    ``"sample"`` or ``"mean"`` for the block, then restore each one's own setting (also on errors)."""
    dropouts = [m for m in model.modules() if isinstance(m, MCDropout)]
    variationals = [m for m in model.modules() if isinstance(m, VariationalConv1x1)]
    saved = [m.mc for m in dropouts], [m.mode for m in variationals]
    try:
        for m in dropouts:
            m.mc = sample
        for m in variationals:
            m.mode = "sample" if sample else "mean"
        yield model
    finally:
        for m, s in zip(dropouts, saved[0], strict=True):
            m.mc = s
        for m, s in zip(variationals, saved[1], strict=True):
            m.mode = s


@contextlib.contextmanager
def mc_mode(model: nn.Module) -> Iterator[nn.Module]:
    """Keep dropout and weight sampling on in eval mode (Monte-Carlo passes), then restore.

    Calls of the model in the block are stochastic; :meth:`BayesianRefiner.predict` stays the
    deterministic single pass even here (it clears the flags for its own call).

    Args:
        model: any module; its :class:`~kstereo.layers.MCDropout` and
            :class:`~kstereo.layers.VariationalConv1x1` layers are switched.

    Example:
        >>> import torch
        >>> from kstereo.models import BayesianRefiner
        >>> model = BayesianRefiner().eval()
        >>> d, v, s = torch.rand(1, 1, 8, 8), torch.rand(1, 7, 8, 8), torch.ones(1, 7, 8, 8)
        >>> with mc_mode(model):
        ...     torch.equal(model(d, v, s).disparity, model(d, v, s).disparity)
        False
        >>> torch.equal(model(d, v, s).disparity, model(d, v, s).disparity)
        True
    """
    with stochastic_layers(model, sample=True):
        yield model
