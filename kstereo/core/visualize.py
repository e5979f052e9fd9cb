"""Pictures: colourised disparity, p_out and error maps, as uint8 RGB arrays or PNG files, and a
pipeline result drawn on matplotlib axes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

__all__ = ["colorize", "draw_result", "save_png"]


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


def _plane(image: torch.Tensor | np.ndarray) -> np.ndarray:
    """The first item of a ``(B, C, H, W)``, ``(C, H, W)`` or ``(H, W)`` image as ``(H, W)`` or ``(H, W, 3)``."""
    array = image.detach().cpu().numpy() if torch.is_tensor(image) else np.asarray(image)
    while array.ndim > 3:
        array = array[0]
    if array.ndim == 3:
        array = array[0] if array.shape[0] == 1 else np.moveaxis(array[:3], 0, -1)
    return array.astype(np.float32)


def draw_result(axes, left: torch.Tensor | np.ndarray, result, vmax: float | None = None, titles: bool = True) -> None:
    """Draw a pipeline result on four matplotlib axes: the left image, the refined disparity,
    ``p_out`` and the semi-dense map (the validated pixels; black elsewhere).

    The caller makes the figure (``pyplot`` in a script, ``matplotlib.figure.Figure`` where no
    pyplot state is wanted), so this works with any backend and layout.

    Args:
        axes: four matplotlib axes, e.g. ``plt.subplots(1, 4)[1]``.
        left: the left image, ``(B, C, H, W)`` (the first item is drawn), ``(C, H, W)`` or ``(H, W)``,
            values in ``[0, 1]``.
        result: a :class:`~kstereo.inference.pipeline.PipelineResult` (``disparity``, ``p_out``
            and ``validated``; the first item of the batch is drawn).
        vmax: the top of the disparity colour scale (default: the largest validated disparity).
        titles: title each panel.

    Example:
        >>> import matplotlib.figure
        >>> from kstereo.inference import PipelineResult
        >>> d = torch.arange(48.0).view(1, 1, 6, 8) / 4  # 0 to 11.75 px
        >>> result = PipelineResult(d, torch.full_like(d, 0.5), d, d > 5)
        >>> axes = matplotlib.figure.Figure().subplots(1, 4)
        >>> draw_result(axes, torch.rand(1, 1, 6, 8), result)
        >>> [ax.get_title() for ax in axes]
        ['left image', 'refined disparity', 'p_out', 'semi-dense (56%)']
    """
    axes = list(np.ravel(axes))
    if len(axes) != 4:
        raise ValueError(f"draw_result needs four axes, got {len(axes)}")
    disparity = _plane(result.disparity)
    validated = _plane(result.validated) > 0
    if vmax is None:
        vmax = float(disparity[validated].max()) if validated.any() else float(np.nanmax(disparity))
    image = _plane(left)
    panels = [
        (image, "gray" if image.ndim == 2 else None, 0.0, 1.0, "left image"),
        (disparity, "turbo", 0.0, vmax, "refined disparity"),
        (_plane(result.p_out), "viridis", 0.0, 1.0, "p_out"),
        (colorize(np.where(validated, disparity, np.inf), 0.0, vmax), None, None, None,
         f"semi-dense ({100 * validated.mean():.0f}%)"),
    ]  # fmt: skip
    for ax, (values, cmap, lo, hi, title) in zip(axes, panels, strict=True):
        ax.imshow(values, cmap=cmap, vmin=lo, vmax=hi, interpolation="nearest")
        ax.set_axis_off()
        if titles:
            ax.set_title(title)
