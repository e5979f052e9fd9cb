"""Intel RealSense sources: a recording (``.db3`` / ``.bag``) and a live D4xx camera.

Both read the rectified infrared pair (IR 1 left, IR 2 right, ``Y8``) through ``rs.pipeline``
and take the calibration from the stream profiles (see :mod:`kstereo.sources.sdk`). Frames are
``(1, 1, H, W)`` float tensors in [0, 1]; the baseline, and so the points, are in metres.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import torch

from kstereo.sources.base import FramePair, PairSource, SourceError
from kstereo.sources.sdk import import_realsense, select_device, stream_calibration

__all__ = ["RECORDING_SUFFIXES", "RealSenseCamera", "RealSenseRecording", "configure_depth_sensor"]

RECORDING_SUFFIXES = (".db3", ".bag")


def _frame_tensor(frame) -> torch.Tensor:
    """A ``Y8`` video frame as a ``(1, 1, H, W)`` float tensor in [0, 1] (copied out of the SDK's buffer)."""
    import numpy as np

    pixels = np.asanyarray(frame.get_data())
    return torch.from_numpy(pixels.astype(np.float32) / 255.0)[None, None]


def _describe(profiles) -> str:
    return ", ".join(f"{p.stream_name()} {str(p.format()).rsplit('.', 1)[-1].upper()}" for p in profiles) or "none"


class _PipelineSource(PairSource):
    """What the recording and the camera share: an ``rs.pipeline`` and the IR pair it delivers."""

    #: seconds without a pair before a live stream counts as stalled
    timeout = 5.0
    origin = "RealSense"
    #: what a failed start means for this source
    start_failure = "cannot start streaming"

    def __init__(self) -> None:
        self.rs = import_realsense()
        self.pipeline = None
        self.calibration = None
        self.size = (0, 0)  # (width, height) of the IR streams, once started

    def _start(self, config) -> None:
        """Check the IR pair and read its calibration from the resolved streams, then start."""
        self.pipeline = self.rs.pipeline()
        try:
            resolved = config.resolve(self.rs.pipeline_wrapper(self.pipeline))
        except RuntimeError as err:
            self.pipeline = None
            raise SourceError(f"{self.origin}: {self.start_failure} ({err})") from err
        try:  # nothing streams yet: refusing here never stops a pipeline mid-start
            self._check(resolved.get_streams())
        except SourceError:
            self.pipeline = None
            raise
        self._prepare(resolved)
        try:
            profile = self.pipeline.start(config)
        except RuntimeError as err:
            self.pipeline = None
            raise SourceError(f"{self.origin}: cannot start streaming ({err})") from err
        self._started(profile)

    def _check(self, profiles) -> None:
        """Set :attr:`calibration` and :attr:`size` from the IR 1 and IR 2 profiles, or refuse them."""
        streams = {(p.stream_type(), p.stream_index()): p for p in profiles}
        missing = [i for i in (1, 2) if (self.rs.stream.infrared, i) not in streams]
        if missing:
            names = " and ".join(f"IR {i}" for i in missing)
            raise SourceError(f"{self.origin}: no {names} stream (has {_describe(streams.values())})")
        ir1, ir2 = streams[self.rs.stream.infrared, 1], streams[self.rs.stream.infrared, 2]
        try:
            self.calibration = stream_calibration(ir1, ir2)
        except SourceError as err:
            raise SourceError(f"{self.origin}: {err}") from err
        intrinsics = ir1.as_video_stream_profile().get_intrinsics()
        self.size = (intrinsics.width, intrinsics.height)

    def _prepare(self, resolved) -> None:
        """Hook between the checks and the start (the playback mode)."""

    def _started(self, profile) -> None:
        """Hook after a successful start (device options)."""

    def _finished(self) -> bool:
        """Whether the stream has ended (a recording played to its end); a live one never does."""
        return False

    def _next_frames(self):
        """The next frameset, or ``None`` at the end of the stream."""
        waited = 0.0
        while True:
            ok, frames = self.pipeline.try_wait_for_frames(250)
            if ok:
                return frames
            if self._finished():
                ok, frames = self.pipeline.try_wait_for_frames(500)  # one in flight at the end
                return frames if ok else None
            waited += 0.25
            if waited >= self.timeout:
                raise SourceError(f"{self.origin}: no frames for {self.timeout:.0f} s")

    def named(self) -> Iterator[tuple[str, FramePair]]:
        if self.pipeline is None:
            raise SourceError(f"{self.origin}: the source is closed")
        index = 0
        while (frames := self._next_frames()) is not None:
            left, right = frames.get_infrared_frame(1), frames.get_infrared_frame(2)
            if not (left and right):
                continue  # a frameset the syncer split: one view only
            yield f"frame_{index:06d}", FramePair(_frame_tensor(left), _frame_tensor(right), self.calibration)
            index += 1

    def close(self) -> None:
        if self.pipeline is not None:
            try:
                self.pipeline.stop()
            except RuntimeError:
                pass  # never started, or stopped already
            self.pipeline = None


class RealSenseRecording(_PipelineSource):
    """The IR pairs of a RealSense recording (``.db3``, or the older ``.bag``), each frame once.

    Played as fast as the reader consumes it (no frame is dropped), with the calibration the
    recording holds: :attr:`calibration`.

    Args:
        path: the recording.

    Raises:
        FileNotFoundError: there is no such file.
        SourceError: not a recording, no IR 1 / IR 2 stream, or the streams are not rectified Y8.

    Example:
        >>> with RealSenseRecording("recording.db3") as recording:  # doctest: +SKIP
        ...     for left, right, calibration in recording:
        ...         print(left.shape, calibration.baseline)
        torch.Size([1, 1, 480, 848]) 0.05
    """

    def __init__(self, path: str | Path) -> None:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: recording not found")
        if path.suffix.lower() not in RECORDING_SUFFIXES:
            raise SourceError(f"{path}: not a RealSense recording (expected {' or '.join(RECORDING_SUFFIXES)})")
        super().__init__()
        self.path, self.origin = path, str(path)
        self.playback = None
        self.start_failure = "cannot be read as a RealSense recording"
        config = self.rs.config()
        try:
            config.enable_device_from_file(str(path), repeat_playback=False)
        except RuntimeError as err:
            raise SourceError(f"{path}: cannot be read as a RealSense recording ({err})") from err
        self._start(config)

    def _prepare(self, resolved) -> None:
        # Non-real-time before the start: set after it, the first frames can already be
        # overwritten in the pipeline's queue (measured: 2 of 3 lost in 2 of 30 plays).
        self.playback = resolved.get_device().as_playback()
        self.playback.set_real_time(False)  # as fast as read, no frame dropped

    def _finished(self) -> bool:
        return self.playback.current_status() == self.rs.playback_status.stopped


class RealSenseCamera(_PipelineSource):
    """Live IR pairs of a connected D4xx camera, with the dot projector on.

    Args:
        serial: the device's serial number; ``None``: the only one connected.
        width, height, fps: the IR streams' mode (848x480 at 30 fps is the D4xx's best depth mode).
        emitter: switch the dot projector on (active stereo) or off.
        exposure: manual exposure in microseconds; ``None``: auto exposure.
        laser_power: projector power in mW; ``None``: the device's setting.

    Raises:
        SourceError: no device, the serial is not connected, the mode is not offered.

    Example:
        >>> with RealSenseCamera(exposure=8500) as camera:  # doctest: +SKIP
        ...     left, right, calibration = next(iter(camera))
        >>> calibration.baseline  # doctest: +SKIP
        0.0501
    """

    def __init__(
        self,
        serial: str | None = None,
        width: int = 848,
        height: int = 480,
        fps: int = 30,
        emitter: bool = True,
        exposure: float | None = None,
        laser_power: float | None = None,
    ) -> None:
        super().__init__()
        self.emitter, self.exposure, self.laser_power = emitter, exposure, laser_power
        rs = self.rs
        info = rs.camera_info
        devices = [(d.get_info(info.serial_number), d.get_info(info.name)) for d in rs.context().query_devices()]
        self.serial = select_device(devices, serial)
        self.origin = f"RealSense {self.serial}"
        config = rs.config()
        config.enable_device(self.serial)
        for index in (1, 2):
            config.enable_stream(rs.stream.infrared, index, width, height, rs.format.y8, fps)
        self.start_failure = f"does not stream IR 1 and 2 at {width}x{height} Y8 {fps} fps"
        self._start(config)

    def _started(self, profile) -> None:
        sensor = profile.get_device().first_depth_sensor()
        try:
            configure_depth_sensor(self.rs, sensor, self.emitter, self.exposure, self.laser_power)
        except SourceError as err:
            self.close()
            raise SourceError(f"{self.origin}: {err}") from err


def configure_depth_sensor(
    rs, sensor, emitter: bool = True, exposure: float | None = None, laser_power: float | None = None
) -> None:
    """Set the projector and exposure options of a D4xx depth (stereo) sensor.

    Args:
        rs: the ``pyrealsense2`` module.
        sensor: the device's depth sensor (``device.first_depth_sensor()``).
        emitter: projector on (``emitter_enabled`` 1) or off.
        exposure: manual exposure in microseconds; ``None``: auto exposure.
        laser_power: projector power in mW; ``None``: left as it is.

    Raises:
        SourceError: the sensor lacks an option or refuses a value (out of its range).
    """
    settings = [(rs.option.emitter_enabled, 1.0 if emitter else 0.0)]
    if laser_power is not None:
        settings.append((rs.option.laser_power, float(laser_power)))
    if exposure is None:
        settings.append((rs.option.enable_auto_exposure, 1.0))
    else:
        settings += [(rs.option.enable_auto_exposure, 0.0), (rs.option.exposure, float(exposure))]
    for option, value in settings:
        name = option.name
        if not sensor.supports(option):
            raise SourceError(f"the depth sensor has no {name} option")
        try:
            sensor.set_option(option, value)
        except RuntimeError as err:
            raise SourceError(f"cannot set {name} to {value:g} ({err})") from err
