"""Frame-pair sources: image files, RealSense recordings and live RealSense cameras.

Every source yields :class:`FramePair` ``(left, right, calibration)``; :meth:`PairSource.named`
also gives each pair's name. The RealSense sources need the extra ``kstereo[realsense]``
(``pyrealsense2``), imported only when one is opened.

Example:
    >>> from kstereo.sources import FilePairs, FramePair
    >>> FramePair._fields
    ('left', 'right', 'calibration')
"""

from kstereo.sources.base import FilePairs, FramePair, PairSource, SourceError
from kstereo.sources.realsense import RECORDING_SUFFIXES, RealSenseCamera, RealSenseRecording, configure_depth_sensor
from kstereo.sources.sdk import import_realsense, rectified_calibration, select_device, stream_calibration
from kstereo.sources.software import to_sensor_pixels, write_recording

__all__ = [
    "RECORDING_SUFFIXES",
    "FilePairs",
    "FramePair",
    "PairSource",
    "RealSenseCamera",
    "RealSenseRecording",
    "SourceError",
    "configure_depth_sensor",
    "import_realsense",
    "rectified_calibration",
    "select_device",
    "stream_calibration",
    "to_sensor_pixels",
    "write_recording",
]
