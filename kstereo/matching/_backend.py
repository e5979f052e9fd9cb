"""Which tensors the compiled CPU kernels (numba) may take: one rule for every kernel."""

from __future__ import annotations

import torch


def numba_available() -> bool:
    """Whether the compiled CPU kernel can be used (numba is installed)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def compiled_kernels_apply(*tensors: torch.Tensor, dtype: torch.dtype | None = None) -> bool:
    """Whether a numba kernel can stand in for the PyTorch form on ``tensors``: all on the CPU
    (and of ``dtype``, where the kernel needs one), none needing a gradient, numba installed."""
    on_cpu = all(t.device.type == "cpu" and (dtype is None or t.dtype == dtype) for t in tensors)
    needs_grad = torch.is_grad_enabled() and any(t.requires_grad for t in tensors)
    return on_cpu and not needs_grad and numba_available()
