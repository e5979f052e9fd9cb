"""From disparity to 3D: the rectified pair's calibration and the validated point cloud.

For a rectified pair with focal length :math:`f` (px), baseline :math:`B` and principal
point :math:`(c_x, c_y)` of the left camera, a pixel :math:`(x, y)` with disparity :math:`d`
lies at depth :math:`Z = f B / (d + d_{offs})` and at
:math:`X = (x - c_x) Z / f,\\ Y = (y - c_y) Z / f`. :math:`d_{offs}` is the principal points'
horizontal offset :math:`c_{x,1} - c_{x,0}` (Middlebury's ``doffs``; 0 for most rigs). The
points are in the unit of the baseline.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from kstereo.core.checks import check_finite_number, check_shape

__all__ = ["StereoCalibration", "disparity_to_points"]


@dataclass(frozen=True)
class StereoCalibration:
    """Intrinsics of the rectified left camera and the baseline.

    Args:
        focal: focal length in pixels.
        baseline: distance between the camera centres (its unit is the point cloud's).
        cx, cy: principal point of the left camera (px).
        doffs: ``cx_right - cx_left`` (px), Middlebury's ``doffs``.

    Example:
        >>> StereoCalibration.parse("700,0.12,320,240")
        StereoCalibration(focal=700.0, baseline=0.12, cx=320.0, cy=240.0, doffs=0.0)
    """

    focal: float
    baseline: float
    cx: float
    cy: float
    doffs: float = 0.0

    def __post_init__(self) -> None:
        for name in ("focal", "baseline"):
            check_finite_number(getattr(self, name), f"calibration {name}", minimum=0.0, strict=True)
        for name in ("cx", "cy", "doffs"):
            check_finite_number(getattr(self, name), f"calibration {name}")

    @classmethod
    def from_middlebury(cls, path: str | Path) -> StereoCalibration:
        """Read a Middlebury ``calib.txt`` (``cam0``, ``doffs``, ``baseline`` in mm)."""
        from kstereo.data.io import DataError
        from kstereo.data.middlebury import read_calib

        calib = read_calib(path)
        missing = [k for k in ("focal", "baseline") if k not in calib]
        if missing:
            raise DataError(f"{path}: calib.txt lacks {', '.join('cam0' if k == 'focal' else k for k in missing)}")
        return cls(calib["focal"], calib["baseline"], calib["cx"], calib["cy"], float(calib.get("doffs", 0.0)))

    @classmethod
    def parse(cls, spec: str) -> StereoCalibration:
        """``"f,baseline,cx,cy[,doffs]"`` or the path of a Middlebury ``calib.txt``."""
        if Path(spec).is_file():
            return cls.from_middlebury(spec)
        parts = spec.split(",")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            values = []
        if len(values) not in (4, 5):
            raise ValueError(f"--calib must be 'focal,baseline,cx,cy[,doffs]' or an existing calib.txt, got {spec!r}")
        return cls(*values)

    def camera_matrix(self, dtype: torch.dtype = torch.float32, device: torch.device | None = None) -> torch.Tensor:
        """The left camera's :math:`3 \\times 3` intrinsics :math:`K`."""
        f, cx, cy = self.focal, self.cx, self.cy
        return torch.tensor([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]], dtype=dtype, device=device)


def disparity_to_points(
    disparity: torch.Tensor, calibration: StereoCalibration, mask: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """3D points of the pixels of ``mask`` (default: all) with a finite, positive depth.

    Depth and back-projection are Kornia's (:func:`kornia.geometry.depth.depth_from_disparity`,
    :func:`kornia.geometry.depth.depth_to_3d_v2`).

    Args:
        disparity: left-view disparity in pixels.
        calibration: the rectified pair's calibration.
        mask: pixels to keep (the validated ones).

    Returns:
        ``(points, index)``: :math:`(N, 3)` points and the flat pixel indices they come from.

    Shape:
        - disparity, mask: :math:`(H, W)`

    Example:
        >>> calib = StereoCalibration(focal=100.0, baseline=0.1, cx=1.0, cy=1.0)
        >>> points, index = disparity_to_points(torch.full((3, 3), 10.0), calib)
        >>> points[4].tolist(), index.numel()
        ([0.0, 0.0, 1.0], 9)
    """
    from kornia.geometry.depth import depth_from_disparity, depth_to_3d_v2

    check_shape(disparity, "disparity", ["H", "W"])
    keep = torch.isfinite(disparity) & (disparity + calibration.doffs > 0)
    if mask is not None:
        check_shape(mask, "mask", ["H", "W"])
        if mask.shape != disparity.shape:
            raise ValueError(f"mask {tuple(mask.shape)} must match disparity {tuple(disparity.shape)}")
        keep &= mask.bool()
    shifted = torch.where(keep, disparity + calibration.doffs, torch.ones_like(disparity))
    depth = depth_from_disparity(shifted, calibration.baseline, calibration.focal)
    points = depth_to_3d_v2(depth[None], calibration.camera_matrix(disparity.dtype, disparity.device)[None])[0]
    index = keep.flatten().nonzero()[:, 0]
    return points.reshape(-1, 3)[index], index
