"""The peers the refiner is judged against: closed-form sub-pixel baselines, OpenCV SGBM, and
the simple confidences (ZNCC peak, left-right consistency) its ``p_out`` must beat."""

from __future__ import annotations

import math

import numpy as np
import torch

from kstereo.matching import HierarchicalZNCCMatcher, MatchResult
from kstereo.matching.subpixel import cost_interpolation, image_interpolation

__all__ = ["baseline_predictions", "left_right_difference", "opencv_sgbm", "sgbm_disparity", "to_uint8"]


def opencv_sgbm(max_disparity: int):
    """OpenCV's semi-global matcher (3-way, 5x5 blocks, P1/P2 for 5x5), the classical peer of the
    evaluation and the benchmarks; ``None`` without OpenCV. ``compute`` gives 16x disparities.

    Example:
        >>> sgbm = opencv_sgbm(70)
        >>> sgbm is None or sgbm.getNumDisparities()  # rounded up to a multiple of 16
        80
    """
    try:
        import cv2
    except ImportError:
        return None
    ndisp = int(math.ceil((max_disparity + 1) / 16) * 16)
    return cv2.StereoSGBM_create(0, ndisp, 5, P1=8 * 25, P2=32 * 25, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)


def to_uint8(image: torch.Tensor) -> np.ndarray:
    """The first grey frame of a ``(B, 1, H, W)`` tensor in [0, 1] as an 8-bit array (OpenCV's input).

    Shape:
        - Input: :math:`(B, 1, H, W)`
        - Output: :math:`(H, W)` uint8

    Example:
        >>> to_uint8(torch.tensor([[[[0.0, 0.5, 1.0]]]])).tolist()
        [[0, 127, 255]]
    """
    return (image[0, 0].cpu().numpy() * 255).astype(np.uint8)


def sgbm_disparity(sgbm, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """SGBM's disparity of the first pair, ``inf`` where it invalidates a pixel.

    Shape:
        - Input: left, right :math:`(B, 1, H, W)`
        - Output: :math:`(1, 1, H, W)`

    Example:
        >>> left = torch.rand(1, 1, 32, 64)
        >>> sgbm = opencv_sgbm(16)
        >>> sgbm is None or sgbm_disparity(sgbm, left, torch.roll(left, -4, dims=-1)).shape == (1, 1, 32, 64)
        True
    """
    d = torch.from_numpy(sgbm.compute(to_uint8(left), to_uint8(right)).astype(np.float32) / 16.0)[None, None]
    return torch.where(d >= 0, d, torch.full_like(d, math.inf))


def baseline_predictions(
    match: MatchResult, left: torch.Tensor, right: torch.Tensor, window: int, max_disparity: int, sgbm=None
) -> dict[str, torch.Tensor]:
    """Every peer's disparity from one match: integer ZNCC, three cost interpolations, image
    interpolation and, given an ``sgbm``, OpenCV SGBM; each :math:`(B, 1, H, W)`.

    Example:
        >>> matcher = HierarchicalZNCCMatcher(8, levels=1)
        >>> left = torch.rand(1, 1, 16, 32)
        >>> right = torch.roll(left, -3, dims=-1)
        >>> preds = baseline_predictions(matcher(left, right), left, right, 7, 8, opencv_sgbm(8))
        >>> list(preds)[:2], preds["image interp."].shape
        (['integer ZNCC', 'cost interp. (parabola)'], torch.Size([1, 1, 16, 32]))
    """
    preds = {"integer ZNCC": match.disparity}
    for method in ("parabola", "equiangular", "gaussian"):
        preds[f"cost interp. ({method})"] = cost_interpolation(
            match.disparity, match.cost_volume, match.support, method
        )
    preds["image interp."] = image_interpolation(left, right, match.disparity, window, max_disparity)
    if sgbm is not None:
        preds["OpenCV SGBM"] = sgbm_disparity(sgbm, left, right)
    return preds


def left_right_difference(
    matcher: HierarchicalZNCCMatcher, left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor
) -> torch.Tensor:
    """``|d_left(x) - d_right(x - d_left(x))|``, the left-right consistency of an integer map.

    The right view's disparity comes from matching the mirrored pair. Pixels whose match
    leaves the right image get 1000 (least consistent).

    Shape:
        - Input: left, right :math:`(B, C, H, W)`; disparity :math:`(B, 1, H, W)` integer-valued
        - Output: :math:`(B, 1, H, W)`

    Example:
        >>> matcher = HierarchicalZNCCMatcher(8, levels=1)
        >>> left = torch.rand(1, 1, 16, 32)
        >>> right = torch.roll(left, -3, dims=-1)
        >>> diff = left_right_difference(matcher, left, right, matcher(left, right).disparity)
        >>> float(diff[..., 8:-8].median())
        0.0
    """
    right_d = matcher(right.flip(-1), left.flip(-1)).disparity.flip(-1)
    xs = torch.arange(left.shape[-1], device=disparity.device).view(1, 1, 1, -1) - disparity.long()
    back = torch.gather(right_d, 3, xs.clamp(0, left.shape[-1] - 1))
    return torch.where(xs >= 0, (back - disparity).abs(), torch.full_like(back, 1e3))
