import itertools

import pytest
import torch

from kstereo.sources import RealSenseCamera, RealSenseRecording, SourceError, configure_depth_sensor


def test_recording_yields_every_pair_with_its_calibration(small_recording, small_frames, small_calibration):
    with RealSenseRecording(small_recording) as recording:
        assert recording.size == (64, 48)
        named = list(recording.named())
    assert [name for name, _ in named] == ["frame_000000", "frame_000001", "frame_000002"]
    for (_, (left, right, calibration)), (true_left, true_right) in zip(named, small_frames, strict=True):
        assert left.shape == right.shape == (1, 1, 48, 64) and left.dtype == torch.float32
        torch.testing.assert_close(left[0, 0], true_left, rtol=0, atol=1e-6)  # 8-bit frames come back exactly
        torch.testing.assert_close(right[0, 0], true_right, rtol=0, atol=1e-6)
        assert (calibration.focal, calibration.cx, calibration.cy) == (
            small_calibration.focal,
            small_calibration.cx,
            small_calibration.cy,
        )
        assert calibration.baseline == pytest.approx(small_calibration.baseline, rel=1e-6)  # stored as float32
        assert calibration.doffs == pytest.approx(small_calibration.doffs)


def test_recording_iterates_as_triples(small_recording):
    recording = RealSenseRecording(small_recording)
    assert [tuple(left.shape) for left, _, _ in recording] == [(1, 1, 48, 64)] * 3
    recording.close()
    with pytest.raises(SourceError, match="closed"):
        next(iter(recording))


def test_recording_errors(rs, tmp_path, broken_recordings):
    with pytest.raises(FileNotFoundError, match="recording not found"):
        RealSenseRecording(tmp_path / "none.db3")
    (tmp_path / "frames.png").write_bytes(b"")
    with pytest.raises(SourceError, match=r"not a RealSense recording \(expected .db3 or .bag\)"):
        RealSenseRecording(tmp_path / "frames.png")
    for name in ("garbage.db3", "garbage.bag"):
        with pytest.raises(SourceError, match=f"{name}: cannot be read as a RealSense recording"):
            RealSenseRecording(broken_recordings / name)
    with pytest.raises(SourceError, match=r"ir1_only.db3: no IR 2 stream \(has Infrared 1 Y8\)"):
        RealSenseRecording(broken_recordings / "ir1_only.db3")
    with pytest.raises(SourceError, match="y16.db3: IR at Y16 is the unrectified calibration format"):
        RealSenseRecording(broken_recordings / "y16.db3")


def test_camera_without_a_device(rs):
    if len(rs.context().query_devices()):
        pytest.skip("a RealSense device is connected")
    with pytest.raises(SourceError, match="no RealSense device is connected"):
        RealSenseCamera()
    with pytest.raises(SourceError, match="no RealSense device is connected"):
        RealSenseCamera("123456789")


@pytest.mark.slow
def test_rendered_recording_round_trip(rendered, rendered_recording):
    config, calibration, scenes = rendered
    with RealSenseRecording(rendered_recording) as recording:
        assert recording.size == (848, 480)
        pairs = list(recording)
    assert len(pairs) == len(scenes)
    for (left, right, got), scene in zip(pairs, scenes, strict=True):
        assert got.focal == 430.0 and got.cx == 423.5 and got.cy == 239.5 and got.doffs == 0.0
        assert got.baseline == pytest.approx(0.05, rel=1e-6)
        # the renderer's 8-bit frames are the sensor's Y8 pixels: the truth applies unchanged
        torch.testing.assert_close(left[0], scene["left"], rtol=0, atol=1e-6)
        torch.testing.assert_close(right[0], scene["right"], rtol=0, atol=1e-6)


def depth_sensor(rs, options):
    """A software sensor with the D4xx's options: ``{option: (min, max)}``."""
    device = rs.software_device()
    sensor = device.add_sensor("Stereo Module")
    for option, (low, high) in options.items():
        sensor.add_option(option, rs.option_range(low, high, 1, low), True)
    return device, sensor


def test_configure_depth_sensor(rs):
    options = {
        rs.option.emitter_enabled: (0, 1),
        rs.option.laser_power: (0, 360),
        rs.option.enable_auto_exposure: (0, 1),
        rs.option.exposure: (1, 165000),
    }
    _device, sensor = depth_sensor(rs, options)
    configure_depth_sensor(rs, sensor, emitter=True, exposure=8500, laser_power=150)
    assert [sensor.get_option(o) for o in options] == [1.0, 150.0, 0.0, 8500.0]
    configure_depth_sensor(rs, sensor, emitter=False)
    assert (
        sensor.get_option(rs.option.emitter_enabled) == 0.0 and sensor.get_option(rs.option.enable_auto_exposure) == 1
    )
    with pytest.raises(SourceError, match=r"cannot set exposure to 1e\+06 \(out of range"):
        configure_depth_sensor(rs, sensor, exposure=1e6)
    _device, bare = depth_sensor(rs, {rs.option.emitter_enabled: (0, 1)})
    with pytest.raises(SourceError, match="the depth sensor has no enable_auto_exposure option"):
        configure_depth_sensor(rs, bare)


def test_a_stalled_stream_is_an_error(rs, small_recording):
    source = RealSenseRecording(small_recording)
    source.timeout = 0.5
    source._finished = lambda: False  # as a live stream: it never ends by itself
    assert len(list(itertools.islice(source, 3))) == 3
    with pytest.raises(SourceError, match="no frames for 0 s"):
        next(iter(source))
    source.close()
