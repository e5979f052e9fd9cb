"""The engine of :func:`kstereo.matching.zncc.zncc_cost_volume`: channel groups, any integer
disparity range, no tensor-valued Python control flow (so ``torch.compile(fullgraph=True)``
traces it), and a backward that recomputes each chunk of disparities instead of keeping it.

Tensors here are centred window stacks ``(B, G, c, H, W)``: ``G`` channel groups of ``c``
channels, each group's channels forming one window vector.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch.autograd.function import once_differentiable

from kstereo.core.box import box_sum

__all__ = ["grouped_volume", "shift_columns"]


def padded_box_sum(x: torch.Tensor, window: int) -> torch.Tensor:
    """Sum over a ``window x window`` neighbourhood with zeros outside the image."""
    pad = window // 2
    return box_sum(F.pad(x, (pad, pad, pad, pad)), window)


def zncc_from_sums(
    count: torch.Tensor,
    s_l: torch.Tensor,
    s_r: torch.Tensor,
    s_ll: torch.Tensor,
    s_rr: torch.Tensor,
    s_lr: torch.Tensor,
    eps: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """ZNCC and texturedness from the window sums of the two images.

    Args:
        count: values in each window (0 where it lies wholly outside the other image).
        s_l, s_r: window sums of each image.
        s_ll, s_rr: window sums of their squares.
        s_lr: window sums of their product.
        eps: textureless floor on the product of the window variances.

    Returns:
        The ZNCC in ``[-1, 1]`` (0 where textureless or empty) and where both windows have texture.
    """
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


def shift_columns(x: torch.Tensor, d: int) -> torch.Tensor:
    """``out[..., x] = x[..., x - d]``, zero where ``x - d`` leaves ``[0, W)``; ``d`` a Python int.

    Example:
        >>> shift_columns(torch.arange(1.0, 5.0), 1).tolist(), shift_columns(torch.arange(1.0, 5.0), -2).tolist()
        ([0.0, 1.0, 2.0, 3.0], [3.0, 4.0, 0.0, 0.0])
    """
    width = x.shape[-1]
    if abs(d) >= width:
        return torch.zeros_like(x)
    if d >= 0:
        return F.pad(x[..., : width - d], (d, 0))
    return F.pad(x[..., -d:], (0, -d))


def _chunk(
    left: torch.Tensor, right: torch.Tensor, ds: list[int], window: int, eps: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """ZNCC of the centred stacks for the disparities ``ds``: ``(B, G, len(ds), H, W)`` twice."""
    batch, groups, channels, height, width = left.shape
    k = len(ds)
    # Channel sums first: the window vector spans every channel of its group.
    l_sum, l_sq = left.sum(2, keepdim=True), (left * left).sum(2, keepdim=True)
    r_sum, r_sq = right.sum(2), (right * right).sum(2)
    columns = torch.arange(width, device=left.device)
    shifts = torch.tensor(ds, device=left.device)[:, None]
    # Column mask: the pixel x - d exists in the other image.
    mask = ((columns[None, :] >= shifts) & (columns[None, :] < shifts + width)).to(left.dtype)
    mask = mask[None, None, :, None, :].expand(batch, groups, k, height, width)
    shifted = torch.stack([shift_columns(right, d) for d in ds], 2)  # (B, G, k, c, H, W)
    r_sum_d = torch.stack([shift_columns(r_sum, d) for d in ds], 2)
    r_sq_d = torch.stack([shift_columns(r_sq, d) for d in ds], 2)
    lr = (left[:, :, None] * shifted).sum(3)
    planes = (mask * channels, l_sum * mask, r_sum_d, l_sq * mask, r_sq_d, lr)
    sums = [padded_box_sum(q.reshape(batch, groups * k, height, width), window) for q in planes]
    zncc, textured = zncc_from_sums(*sums, eps=eps)
    valid = textured & (sums[0] >= float(window * window * channels) - 0.5)
    shape = (batch, groups, k, height, width)
    return zncc.view(shape), valid.view(shape)


def _chunks(disparities: range, chunk: int) -> list[list[int]]:
    return [list(disparities[i : i + chunk]) for i in range(0, len(disparities), chunk)]


def _volume(
    left: torch.Tensor, right: torch.Tensor, disparities: range, window: int, eps: float, chunk: int
) -> tuple[torch.Tensor, torch.Tensor]:
    parts = [_chunk(left, right, ds, window, eps) for ds in _chunks(disparities, chunk)]
    return torch.cat([p[0] for p in parts], 2), torch.cat([p[1] for p in parts], 2)


class _RecomputedVolume(torch.autograd.Function):
    """Saves only the two centred stacks; backward rebuilds one chunk of disparities at a time
    and differentiates it, so autograd never holds the ``(B, G, k, c, H, W)`` products."""

    @staticmethod
    def forward(ctx, left, right, disparities, window, eps, chunk):
        volume, valid = _volume(left, right, disparities, window, eps, chunk)
        ctx.save_for_backward(left, right)
        ctx.settings = (disparities, window, eps, chunk)
        ctx.mark_non_differentiable(valid)
        return volume, valid

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_volume, _grad_valid):
        left, right = ctx.saved_tensors
        disparities, window, eps, chunk = ctx.settings
        grad_left, grad_right = torch.zeros_like(left), torch.zeros_like(right)
        start = 0
        for ds in _chunks(disparities, chunk):
            with torch.enable_grad():
                a, b = left.detach().requires_grad_(), right.detach().requires_grad_()
                part, _ = _chunk(a, b, ds, window, eps)
                grads = torch.autograd.grad(part, (a, b), grad_volume[:, :, start : start + len(ds)], allow_unused=True)
            # a chunk wholly beyond the width never reads the other image
            for total, grad in zip((grad_left, grad_right), grads, strict=True):
                if grad is not None:
                    total += grad
            start += len(ds)
        return grad_left, grad_right, None, None, None, None


def grouped_volume(
    left: torch.Tensor, right: torch.Tensor, disparities: range, window: int, eps: float, chunk: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Volume and validity ``(B, G, D, H, W)`` of centred stacks, left-referenced, unchecked.

    With autograd on and outside ``torch.compile`` the backward recomputes (see
    :class:`_RecomputedVolume`); under ``torch.compile`` plain autograd runs and the
    compiler's partitioner chooses what to keep.
    """
    needs_grad = torch.is_grad_enabled() and (left.requires_grad or right.requires_grad)
    if not needs_grad or torch.compiler.is_compiling():
        return _volume(left, right, disparities, window, eps, chunk)
    return _RecomputedVolume.apply(left, right, disparities, window, eps, chunk)
