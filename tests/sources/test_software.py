import numpy as np
import pytest
import torch

from kstereo.sources import to_sensor_pixels, write_recording


def test_to_sensor_pixels():
    image = torch.tensor([[[[0.0, 0.25, 1.0, 1.5]]]])  # (1, 1, H, W); values above 1 saturate
    assert to_sensor_pixels(image).tolist() == [[0, 64, 255, 255]]
    assert to_sensor_pixels(image, "y16").tolist() == [[0, 16384, 65535, 65535]]
    assert to_sensor_pixels(image).flags["C_CONTIGUOUS"]
    with pytest.raises(ValueError, match="one grey image"):
        to_sensor_pixels(np.zeros((3, 4, 5)))
    with pytest.raises(ValueError, match="'y8' or 'y16'"):
        to_sensor_pixels(np.zeros((4, 5)), "rgb8")


def test_write_recording_errors(rs, tmp_path, small_frames, small_calibration):
    with pytest.raises(ValueError, match="with the .db3 extension"):
        write_recording(tmp_path / "x.bag", small_frames, small_calibration)
    with pytest.raises(ValueError, match="no pairs to record"):
        write_recording(tmp_path / "empty.db3", [], small_calibration)
    with pytest.raises(ValueError, match="right .* differs from left"):
        write_recording(tmp_path / "a.db3", [(torch.zeros(4, 6), torch.zeros(4, 5))], small_calibration)
    with pytest.raises(ValueError, match=r"pair 1: size \(4, 5\) differs from the first pair's \(4, 6\)"):
        write_recording(tmp_path / "b.db3", [(torch.zeros(4, 6),) * 2, (torch.zeros(4, 5),) * 2], small_calibration)
