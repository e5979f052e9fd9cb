"""RealSense recordings without a camera: pairs injected into an ``rs.software_device`` and recorded.

The virtual device has one sensor with the infrared streams of a D4xx (index 1 left, 2 right),
the intrinsics of a rectified pair and the IR 1 -> IR 2 extrinsics ``(-baseline, 0, 0)``. Its
recording plays back through :class:`~kstereo.sources.realsense.RealSenseRecording` like one
made with a camera: this is how the tests and the documentation's figure exercise the SDK
path, and how image pairs of another rig become a recording.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch

from kstereo.inference.geometry import StereoCalibration
from kstereo.sources.sdk import import_realsense

__all__ = ["to_sensor_pixels", "write_recording"]


def to_sensor_pixels(image: torch.Tensor | np.ndarray, fmt: str = "y8") -> np.ndarray:
    """An image in [0, 1] (``(H, W)``, ``(1, H, W)`` or ``(1, 1, H, W)``) as ``Y8`` or ``Y16`` pixels.

    Example:
        >>> to_sensor_pixels(torch.tensor([[0.0, 0.5, 1.0]]))
        array([[  0, 128, 255]], dtype=uint8)
        >>> to_sensor_pixels(np.ones((1, 2)), "y16")
        array([[65535, 65535]], dtype=uint16)
    """
    array = image.detach().cpu().numpy() if torch.is_tensor(image) else np.asarray(image)
    while array.ndim > 2 and array.shape[0] == 1:
        array = array[0]
    if array.ndim != 2:
        raise ValueError(f"an infrared frame must be one grey image, got shape {np.shape(image)}")
    if fmt not in ("y8", "y16"):
        raise ValueError(f"format must be 'y8' or 'y16', got {fmt!r}")
    top, dtype = (255, np.uint8) if fmt == "y8" else (65535, np.uint16)
    return np.ascontiguousarray(np.clip(np.round(array * top), 0, top).astype(dtype))


def _intrinsics(rs, width: int, height: int, calibration: StereoCalibration, cx: float):
    intrinsics = rs.intrinsics()
    intrinsics.width, intrinsics.height = width, height
    intrinsics.fx = intrinsics.fy = calibration.focal
    intrinsics.ppx, intrinsics.ppy = cx, calibration.cy
    intrinsics.model, intrinsics.coeffs = rs.distortion.brown_conrady, [0.0] * 5
    return intrinsics


def _device(rs, width: int, height: int, calibration: StereoCalibration, fmt: str, fps: int, streams):
    """A software device with the IR streams ``streams``; returns ``(device, sensor, profiles)``."""
    device = rs.software_device()
    sensor = device.add_sensor("Stereo Module")
    profiles = []
    for index in streams:
        stream = rs.video_stream()
        stream.type, stream.index, stream.uid = rs.stream.infrared, index, index
        stream.width, stream.height, stream.fps = width, height, fps
        stream.bpp, stream.fmt = (1, rs.format.y8) if fmt == "y8" else (2, rs.format.y16)
        cx = calibration.cx + (calibration.doffs if index == 2 else 0.0)
        stream.intrinsics = _intrinsics(rs, width, height, calibration, cx)
        profiles.append(sensor.add_video_stream(stream, index == streams[0]))
    if len(profiles) == 2:
        extrinsics = rs.extrinsics()
        extrinsics.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        extrinsics.translation = [-calibration.baseline, 0.0, 0.0]
        profiles[0].register_extrinsics_to(profiles[1], extrinsics)
    return device, sensor, profiles


def _inject(rs, sensor, profile, pixels: np.ndarray, number: int, fps: int) -> None:
    """Push one frame of ``profile`` into the software sensor."""
    frame = rs.software_video_frame()
    frame.pixels, frame.bpp, frame.stride = pixels, pixels.itemsize, pixels.itemsize * pixels.shape[1]
    frame.timestamp, frame.frame_number = number * 1000.0 / fps, number
    frame.domain, frame.profile = rs.timestamp_domain.hardware_clock, profile.as_video_stream_profile()
    sensor.on_video_frame(frame)


def write_recording(
    path: str | Path,
    pairs: Iterable[tuple[torch.Tensor | np.ndarray, torch.Tensor | np.ndarray]],
    calibration: StereoCalibration,
    fps: int = 30,
    fmt: str = "y8",
    streams: tuple[int, ...] = (1, 2),
) -> int:
    """Record rectified grey pairs as a RealSense recording of IR 1 and IR 2.

    Args:
        path: the recording to write; the SDK requires the ``.db3`` extension.
        pairs: ``(left, right)`` grey images in [0, 1], all of one size.
        calibration: the pair's calibration, baseline in metres (IR 2's principal point is
            ``cx + doffs``).
        fps: the streams' frame rate (sets the timestamps).
        fmt: ``"y8"`` (the rectified format) or ``"y16"`` (to make an unrectified-format file).
        streams: the IR streams to record: ``(1, 2)``, or one of them for a file that lacks one.

    Returns:
        The number of pairs written.

    Example:
        >>> frames = [(torch.rand(48, 64), torch.rand(48, 64))] * 2
        >>> calibration = StereoCalibration(430.0, 0.05, 31.5, 23.5)
        >>> write_recording("pairs.db3", frames, calibration)  # doctest: +SKIP
        2
    """
    rs = import_realsense()
    path = Path(path)
    if path.suffix != ".db3":
        raise ValueError(f"{path}: the RealSense SDK writes recordings with the .db3 extension")
    written, sensor, recorder = 0, None, None
    try:
        for left, right in pairs:
            views = [to_sensor_pixels(left, fmt), to_sensor_pixels(right, fmt)]
            if views[1].shape != views[0].shape:
                raise ValueError(f"pair {written}: right {views[1].shape} differs from left {views[0].shape}")
            if sensor is None:
                size = views[0].shape
                device, sensor, profiles = _device(rs, size[1], size[0], calibration, fmt, fps, tuple(streams))
                recorder = rs.recorder(str(path), device)
                sensor.open(profiles)
                sensor.start(lambda frame: None)  # the recorder takes the frames; nothing else needs them
            if views[0].shape != size:
                raise ValueError(f"pair {written}: size {views[0].shape} differs from the first pair's {size}")
            for index, profile in zip(streams, profiles, strict=True):
                _inject(rs, sensor, profile, views[index - 1], written, fps)
            written += 1
    finally:
        if sensor is not None:
            time.sleep(0.1)  # let the recorder's thread take the last frames
            sensor.stop()
            sensor.close()
    if recorder is None:
        raise ValueError("no pairs to record")
    del recorder  # the file is complete once the recorder is released
    return written
