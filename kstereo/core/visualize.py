"""Pictures: colourised disparity, p_out and error maps, as uint8 RGB arrays or PNG files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

__all__ = ["colorize", "save_png"]


def colorize(
    values: torch.Tensor | np.ndarray,
    vmin: float | None = None,
    vmax: float | None = None,
    cmap: str = "turbo",
    invalid: tuple[int, int, int] = (0, 0, 0),
) -> np.ndarray:
    """Map a 2-D array to ``(H, W, 3)`` uint8 colours; non-finite values get ``invalid``.

    Example:
        >>> colorize(np.array([[0.0, 1.0], [np.inf, 0.5]])).shape
        (2, 2, 3)
    """
    import matplotlib

    array = values.detach().cpu().numpy() if torch.is_tensor(values) else np.asarray(values)
    array = np.squeeze(array).astype(np.float64)
    if array.ndim != 2:
        raise ValueError(f"colorize needs a 2-D map, got shape {array.shape}")
    finite = np.isfinite(array)
    lo = vmin if vmin is not None else (float(array[finite].min()) if finite.any() else 0.0)
    hi = vmax if vmax is not None else (float(array[finite].max()) if finite.any() else 1.0)
    scaled = np.clip((np.where(finite, array, lo) - lo) / max(hi - lo, 1e-12), 0, 1)
    rgb = (matplotlib.colormaps[cmap](scaled)[..., :3] * 255).astype(np.uint8)
    rgb[~finite] = invalid
    return rgb


def save_png(path: str | Path, rgb: np.ndarray) -> None:
    """Write an ``(H, W, 3)`` uint8 array as PNG."""
    from skimage import io as skio

    skio.imsave(str(path), rgb, check_contrast=False)
