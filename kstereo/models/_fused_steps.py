"""The per-pixel steps of :class:`~kstereo.models.fused.FusedRefiner`: every layer after the stem
and the context pooling is a 1x1 layer or an activation, run as matrix products on pixel rows.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from kstereo.layers import LeakyHardswish, MCDropout, VariationalConv1x1

_Step = tuple[Literal["linear", "leaky_relu", "leaky_hardswish", "hardswish_scaled"], object]


def _linear_weights(module: nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
    """(out, in) weight and bias (zeros without one) of a 1x1 layer; variational layers give their means."""
    if isinstance(module, VariationalConv1x1):
        weight, bias = module.weight_mu.flatten(1), module.bias_mu
    else:
        weight, bias = module.weight.flatten(1), module.bias
    return weight, weight.new_zeros(weight.shape[0]) if bias is None else bias


def _prepared(steps: list[_Step]) -> list[_Step]:
    """Steps with each layer's weights as (out, in) contiguous matrix and bias, read once per call.

    A leaky hardswish between two layers becomes PyTorch's hardswish plus a scaled add, two
    passes instead of four: ``x * clamp((x + 1) / 2, 0, 1) = hardswish(3 x) / 3``, so the layer
    before it is scaled by 3 and the layer after it by 1/3.
    """
    out: list[_Step] = []
    scale_next = 1.0
    for i, (kind, arg) in enumerate(steps):
        if kind == "linear":
            weight, bias = _linear_weights(arg)
            arg, scale_next = (weight * scale_next, bias), 1.0
            if i + 2 < len(steps) and steps[i + 1][0] == "leaky_hardswish" and steps[i + 2][0] == "linear":
                arg = (arg[0] * 3.0, arg[1] * 3.0)
        elif kind == "leaky_hardswish" and i >= 1 and steps[i - 1][0] == "linear" and i + 1 < len(steps):
            if steps[i + 1][0] == "linear":
                kind, scale_next = "hardswish_scaled", 1.0 / 3.0
        if kind == "linear":
            arg = (arg[0].contiguous(), arg[1])
        out.append((kind, arg))
    return out


def _is_pointwise_conv(module: nn.Module) -> bool:
    return (
        isinstance(module, nn.Conv2d)
        and module.kernel_size == (1, 1)
        and module.stride == (1, 1)
        and module.dilation == (1, 1)
        and module.groups == 1
    )


def _pointwise_steps(layers: nn.Sequential, name: str) -> list[_Step]:
    """The per-pixel steps of a sequence of 1x1 layers, activations and (flattened) dropout."""
    steps: list[_Step] = []
    for module in layers:
        if isinstance(module, VariationalConv1x1) or _is_pointwise_conv(module):
            steps.append(("linear", module))
        elif isinstance(module, nn.LeakyReLU):
            steps.append(("leaky_relu", float(module.negative_slope)))
        elif isinstance(module, LeakyHardswish):
            steps.append(("leaky_hardswish", module.negative_slope))
        elif isinstance(module, (MCDropout, nn.Dropout, nn.Identity)):
            continue  # flattened in a single pass
        else:
            raise TypeError(f"FusedRefiner cannot fuse layer {type(module).__name__} in {name}")
    return steps


def _run(steps: list[_Step], x: torch.Tensor, owned: bool = False) -> torch.Tensor:
    """Apply prepared ``steps`` to pixel rows; activations work in place, on ``x`` itself only if ``owned``."""
    for kind, arg in steps:
        if kind == "linear":
            weight, bias = arg
            # one product with the bias (F.linear): 5-10% faster than mm then add_ at these sizes
            x, owned = F.linear(x, weight, bias), True
            continue
        if not owned:
            x, owned = x.clone(), True
        if kind == "leaky_relu":
            x = F.leaky_relu_(x, arg)
        elif kind == "hardswish_scaled":  # 3 * leaky_hardswish(u / 3), see _prepared
            x = F.hardswish(x).add_(x, alpha=arg)
        else:  # x * clamp((x + 1) / 2, 0, 1) + slope * x = x * clamp(x / 2 + 1/2 + slope, slope, 1 + slope)
            x = x.mul_(x.mul(0.5).add_(0.5 + arg).clamp_(arg, 1.0 + arg))
    return x
