"""A live view of the refined frames with the Rerun SDK (the extra ``kstereo[view]``).

Per frame, on the timeline ``frame``: the left IR image, the colourised semi-dense disparity
(black where not validated) and p_out under the left camera's pinhole ``world/camera``, and
the validated pixels in 3D, in metres, as ``world/points`` (camera axes: x right, y down,
z forward).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from kstereo.inference.geometry import StereoCalibration

__all__ = ["ENTITIES", "RerunView", "import_rerun", "view_images"]

#: The entity paths one frame logs.
ENTITIES = ("world/camera/left", "world/camera/disparity", "world/camera/p_out", "world/points")


def import_rerun():
    """The ``rerun`` module, or an ``ImportError`` that says how to install it."""
    try:
        import rerun
    except ImportError as err:
        raise ImportError(f"the Rerun SDK cannot be imported ({err}): pip install 'kstereo[view]'") from err
    return rerun


def view_images(left: torch.Tensor, result, max_disparity: float) -> dict[str, np.ndarray]:
    """The pictures of one frame: ``left`` (grey uint8), ``disparity`` and ``p_out`` (RGB uint8).

    Args:
        left: the left image :math:`(1, 1, H, W)` in [0, 1].
        result: the pipeline's :class:`~kstereo.inference.pipeline.PipelineResult` (batch of one).
        max_disparity: the top of the disparity colour scale.

    Example:
        >>> from kstereo.inference import PipelineResult
        >>> d = torch.full((1, 1, 2, 3), 4.0)
        >>> mask = torch.tensor([[[[True, False, True], [True, True, True]]]])
        >>> pictures = view_images(torch.zeros(1, 1, 2, 3), PipelineResult(d, torch.zeros_like(d), d, mask), 8)
        >>> {name: image.shape for name, image in pictures.items()}
        {'left': (2, 3), 'disparity': (2, 3, 3), 'p_out': (2, 3, 3)}
        >>> pictures["disparity"][0, 1].tolist()  # not validated: black
        [0, 0, 0]
    """
    from kstereo.core.visualize import colorize

    disparity = result.disparity[0, 0].cpu()
    semi = torch.where(result.validated[0, 0].cpu(), disparity, torch.full_like(disparity, float("inf")))
    grey = np.clip(np.round(left[0, 0].cpu().numpy() * 255), 0, 255).astype(np.uint8)
    return {
        "left": grey,
        "disparity": colorize(semi, 0, max_disparity),
        "p_out": colorize(result.p_out[0, 0].cpu(), 0, 1, cmap="viridis"),
    }


class RerunView:
    """Streams refined frames to a Rerun viewer, a ``.rrd`` file, or both.

    Args:
        calibration: the camera's (sets the pinhole and the points' scale).
        size: ``(height, width)`` of the frames.
        max_disparity: the top of the disparity colour scale.
        spawn: start a viewer and stream to it.
        save: also write everything to this ``.rrd`` file.

    Example:
        >>> calibration = StereoCalibration(430.0, 0.05, 423.5, 239.5)
        >>> view = RerunView(calibration, (480, 848), 72, save="run.rrd")  # doctest: +SKIP
        >>> view.log(0, left, result)  # doctest: +SKIP
        >>> view.close()  # doctest: +SKIP
    """

    def __init__(
        self,
        calibration: StereoCalibration,
        size: tuple[int, int],
        max_disparity: float,
        spawn: bool = False,
        save: str | Path | None = None,
    ) -> None:
        if not spawn and save is None:
            raise ValueError("RerunView needs spawn=True or a save path")
        rr = self.rr = import_rerun()
        self.calibration, self.max_disparity = calibration, float(max_disparity)
        self.stream = rr.RecordingStream("kstereo")
        sinks = []
        if spawn:
            rr.spawn(connect=False)
            sinks.append(rr.GrpcSink())
        if save is not None:
            sinks.append(rr.FileSink(str(save)))
        self.stream.set_sinks(*sinks)
        height, width = size
        self.stream.log("world", rr.ViewCoordinates.RDF, static=True)
        pinhole = rr.Pinhole(
            focal_length=calibration.focal,
            principal_point=[calibration.cx, calibration.cy],
            width=width,
            height=height,
            image_plane_distance=0.2,
        )
        self.stream.log("world/camera", pinhole, static=True)

    def log(self, index: int, left: torch.Tensor, result) -> int:
        """Log frame ``index``: its pictures and its validated points; returns the number of points."""
        from kstereo.inference.geometry import disparity_to_points

        rr = self.rr
        self.stream.set_time("frame", sequence=index)
        pictures = view_images(left, result, self.max_disparity)
        for name, image in pictures.items():
            self.stream.log(f"world/camera/{name}", rr.Image(image))
        disparity, validated = result.disparity[0, 0].cpu(), result.validated[0, 0].cpu()
        points, flat = disparity_to_points(disparity, self.calibration, validated)
        grey = pictures["left"].reshape(-1)[flat.numpy()]
        self.stream.log("world/points", rr.Points3D(points.numpy(), colors=np.repeat(grey[:, None], 3, 1)))
        return int(points.shape[0])

    def close(self) -> None:
        """Flush everything to the sinks and close them (a ``.rrd`` file is complete after this)."""
        self.stream.flush()
        self.stream.disconnect()
