"""The RealSense SDK for the sources: loading it, and the rectified pair's calibration from its streams.

``pyrealsense2`` (the extra ``kstereo[realsense]``) links against ``libusb-1.0.so.0``; where the
system lacks it, the ``libusb-package`` wheel's copy is loaded first. The D4xx cameras stream
their two infrared imagers as index 1 (left) and 2 (right); at ``Y8`` these are rectified
(no distortion, shared focal length and rows), and the extrinsics from IR1 to IR2 are a pure
translation ``(-baseline, 0, 0)`` in metres. ``Y16`` infrared is the unrectified calibration
format and is refused.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
from collections.abc import Sequence
from types import ModuleType

from kstereo.inference.geometry import StereoCalibration
from kstereo.sources.base import SourceError

__all__ = ["import_realsense", "rectified_calibration", "select_device", "stream_calibration"]

#: Relative tolerance on the rectification checks (square pixels, shared focal length, baseline axis).
TOLERANCE = 5e-3


def _load_libusb() -> None:
    """Load the ``libusb-package`` wheel's libusb where the system has none (before the SDK's import)."""
    if ctypes.util.find_library("usb-1.0"):
        return
    try:
        import libusb_package
    except ImportError:
        return
    path = libusb_package.get_library_path()
    if path is not None:
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)


def import_realsense() -> ModuleType:
    """``pyrealsense2``, with libusb loaded; an ``ImportError`` that says how to install it otherwise.

    Example:
        >>> rs = import_realsense()  # doctest: +SKIP
        >>> rs.format.y8  # doctest: +SKIP
        <format.y8: 9>
    """
    _load_libusb()
    try:
        import pyrealsense2
    except ImportError as err:
        hint = "pip install 'kstereo[realsense]'"
        if "libusb" in str(err):
            hint = "install libusb-1.0 (apt-get install libusb-1.0-0, or pip install libusb-package)"
        raise ImportError(f"the RealSense SDK (pyrealsense2) cannot be imported ({err}): {hint}") from err
    return pyrealsense2


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= TOLERANCE * max(abs(a), 1.0)


def rectified_calibration(
    fmt: str, left, right, rotation: Sequence[float], translation: Sequence[float]
) -> StereoCalibration:
    """The calibration of a rectified IR pair, or a :class:`SourceError` naming what is not rectified.

    Args:
        fmt: the streams' pixel format (``"y8"``; ``"y16"`` is refused: unrectified).
        left, right: the intrinsics of IR1 and IR2 (``width``, ``height``, ``fx``, ``fy``, ``ppx``,
            ``ppy``, ``coeffs``), as ``pyrealsense2.intrinsics`` has them.
        rotation: the IR1 -> IR2 rotation, 9 values (row-major).
        translation: the IR1 -> IR2 translation in metres: ``(-baseline, 0, 0)``.

    Returns:
        Focal length and principal point of IR1, the baseline in metres and
        ``doffs = ppx_right - ppx_left``.

    Example:
        >>> from types import SimpleNamespace as Intrinsics
        >>> ir = Intrinsics(width=848, height=480, fx=430.0, fy=430.0, ppx=423.5, ppy=239.5, coeffs=[0.0] * 5)
        >>> identity = [1, 0, 0, 0, 1, 0, 0, 0, 1]
        >>> rectified_calibration("y8", ir, ir, identity, [-0.05, 0.0, 0.0])
        StereoCalibration(focal=430.0, baseline=0.05, cx=423.5, cy=239.5, doffs=0.0)
        >>> rectified_calibration("y16", ir, ir, identity, [-0.05, 0.0, 0.0])
        Traceback (most recent call last):
        ...
        kstereo.sources.base.SourceError: IR at Y16 is the unrectified calibration format: stream IR 1 and 2 at Y8
    """
    fmt = fmt.lower()
    if fmt == "y16":
        raise SourceError("IR at Y16 is the unrectified calibration format: stream IR 1 and 2 at Y8")
    if fmt != "y8":
        raise SourceError(f"infrared format {fmt.upper()} is not supported: stream IR 1 and 2 at Y8 (rectified)")
    if (left.width, left.height) != (right.width, right.height):
        raise SourceError(f"IR 1 is {left.width}x{left.height} but IR 2 {right.width}x{right.height}")
    problems = []
    if any(abs(c) > 1e-6 for c in (*left.coeffs, *right.coeffs)):
        problems.append("lens distortion coefficients are not zero")
    if not (_close(left.fx, left.fy) and _close(left.fx, right.fx) and _close(left.fy, right.fy)):
        problems.append(f"focal lengths differ (IR 1 {left.fx:.2f}/{left.fy:.2f}, IR 2 {right.fx:.2f}/{right.fy:.2f})")
    if abs(left.ppy - right.ppy) > 0.5:
        problems.append(f"principal rows differ ({left.ppy:.2f} and {right.ppy:.2f})")
    identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    if len(rotation) != 9 or any(abs(r - i) > 1e-4 for r, i in zip(rotation, identity, strict=True)):
        problems.append("IR 1 -> IR 2 rotation is not the identity")
    baseline = -float(translation[0])
    if not baseline > 0 or math.hypot(translation[1], translation[2]) > TOLERANCE * abs(baseline) + 1e-6:
        problems.append(f"IR 1 -> IR 2 translation {list(translation)} is not (-baseline, 0, 0)")
    if problems:
        raise SourceError("the IR pair is not rectified: " + "; ".join(problems))
    return StereoCalibration(float(left.fx), baseline, float(left.ppx), float(left.ppy), float(right.ppx - left.ppx))


def stream_calibration(left_profile, right_profile) -> StereoCalibration:
    """:func:`rectified_calibration` of two ``pyrealsense2`` stream profiles (IR1, IR2)."""
    left, right = left_profile.as_video_stream_profile(), right_profile.as_video_stream_profile()
    fmt = str(left.format()).rsplit(".", 1)[-1]
    if str(right.format()) != str(left.format()):
        raise SourceError(f"IR 1 streams {left.format()} but IR 2 {right.format()}")
    extrinsics = left_profile.get_extrinsics_to(right_profile)
    return rectified_calibration(
        fmt, left.get_intrinsics(), right.get_intrinsics(), list(extrinsics.rotation), list(extrinsics.translation)
    )


def select_device(devices: Sequence[tuple[str, str]], serial: str | None = None) -> str:
    """The serial number to open among ``(serial, name)`` of the connected devices.

    Args:
        devices: the connected devices, ``(serial number, product name)``.
        serial: the one asked for; ``None`` or ``""``: the only one connected.

    Raises:
        SourceError: no device, the serial is not connected, or several and none asked for.

    Example:
        >>> select_device([("123", "Intel RealSense D435")])
        '123'
        >>> select_device([], "123")
        Traceback (most recent call last):
        ...
        kstereo.sources.base.SourceError: no RealSense device is connected
    """
    if not devices:
        raise SourceError("no RealSense device is connected")
    listing = ", ".join(f"{s} ({n})" for s, n in devices)
    if serial:
        if serial not in {s for s, _ in devices}:
            raise SourceError(f"no RealSense device with serial {serial} (connected: {listing})")
        return serial
    if len(devices) > 1:
        raise SourceError(f"{len(devices)} RealSense devices are connected, give one serial: {listing}")
    return devices[0][0]
