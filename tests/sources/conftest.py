"""Fixtures of the source tests: the RealSense SDK (or a skip that says why), rendered frames, recordings.

The rendered frames are the built-in renderer's at RealSense D4xx-like settings: 848x480,
fx 430 px, a 50 mm baseline, disparities 12-60 px (depths 0.36-1.8 m).
"""

from __future__ import annotations

import importlib.util

import pytest
import torch

from kstereo.data.render import RenderConfig, render_scene
from kstereo.inference.geometry import StereoCalibration

REALSENSE_LIKE = {"height": 480, "width": 848, "focal": 430.0, "baseline": 0.05, "min_disparity": 12.0}
SEEDS = (2_000_123, 2_000_124, 2_000_125)


@pytest.fixture(scope="session")
def rs():
    """``pyrealsense2``, or a skip with the reason it cannot be imported."""
    from kstereo.sources import import_realsense

    try:
        return import_realsense()
    except ImportError as err:
        pytest.skip(f"pyrealsense2 cannot be imported: {err}")


@pytest.fixture(scope="session")
def rendered():
    """``(config, calibration, scenes)``: three RealSense-like renders with their ground truth."""
    config = RenderConfig(**REALSENSE_LIKE, max_disparity=60.0)
    calibration = StereoCalibration(config.focal, config.baseline, (config.width - 1) / 2, (config.height - 1) / 2)
    return config, calibration, [render_scene(seed, config) for seed in SEEDS]


@pytest.fixture(scope="session")
def rendered_recording(rs, rendered, tmp_path_factory):
    """The rendered frames injected into a software device and recorded (``.db3``)."""
    from kstereo.sources import write_recording

    _, calibration, scenes = rendered
    path = tmp_path_factory.mktemp("recording") / "rendered.db3"
    assert write_recording(path, [(s["left"], s["right"]) for s in scenes], calibration) == len(scenes)
    return path


SMALL = StereoCalibration(focal=60.0, baseline=0.05, cx=31.5, cy=23.5, doffs=1.5)


@pytest.fixture(scope="session")
def small_calibration():
    """The calibration of the small recordings: principal points 1.5 px apart."""
    return SMALL


@pytest.fixture(scope="session")
def small_frames():
    """Three random 48x64 grey pairs, quantised to 8 bits."""
    g = torch.Generator().manual_seed(0)
    return [tuple(torch.randint(0, 256, (48, 64), generator=g) / 255.0 for _ in "LR") for _ in range(3)]


@pytest.fixture(scope="session")
def small_recording(rs, small_frames, tmp_path_factory):
    """A recording of :func:`small_frames` with :data:`SMALL` (principal points 1.5 px apart)."""
    from kstereo.sources import write_recording

    path = tmp_path_factory.mktemp("small") / "small.db3"
    write_recording(path, small_frames, SMALL)
    return path


@pytest.fixture(scope="session")
def broken_recordings(rs, small_frames, tmp_path_factory):
    """Recordings that must be refused: ``ir1_only`` (no IR 2) and ``y16`` (unrectified format)."""
    from kstereo.sources import write_recording

    folder = tmp_path_factory.mktemp("broken")
    write_recording(folder / "ir1_only.db3", small_frames[:1], SMALL, streams=(1,))
    write_recording(folder / "y16.db3", small_frames[:1], SMALL, fmt="y16")
    (folder / "garbage.db3").write_text("not a database")
    (folder / "garbage.bag").write_text("not a bag")
    return folder


@pytest.fixture(scope="session")
def rendered_run(rendered_recording, tmp_path_factory):
    """The CLI on the rendered recording: 2 of its 3 frames, range from 0.3 m, and the Rerun file if it can."""
    from kstereo.refine import main as refine_main

    output = tmp_path_factory.mktemp("cli")
    args = ["--recording", str(rendered_recording), "--min-depth", "0.3", "--frames", "2", "--output", str(output)]
    rrd = output / "view.rrd" if importlib.util.find_spec("rerun") else None
    assert refine_main(args + (["--rerun-save", str(rrd)] if rrd else [])) == 0
    return output, rrd
