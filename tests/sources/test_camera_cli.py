import json

import numpy as np
import pytest

from kstereo.data.io import read_pfm
from kstereo.refine import main as refine_main


def run(capsys, *args):
    code = refine_main([str(a) for a in args])
    captured = capsys.readouterr()
    return code, captured.err.strip().splitlines()


def read_ply_z(path):
    """The z column of a PLY that write_ply made (float x y z, then uchar colours)."""
    header, body = path.read_bytes().split(b"end_header\n", 1)
    count = int(header.decode().splitlines()[2].split()[-1])
    dtype = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")]
    return np.frombuffer(body, dtype=dtype, count=count)["z"].astype(np.float64)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--realsense", "--recording", "x.db3", "--min-depth", "0.3"], "give --realsense or --recording, not both"),
        (["l.png", "r.png", "--recording", "x.db3", "--min-depth", "0.3"], "give no LEFT RIGHT or --pairs"),
        (["--recording", "x.db3", "--min-depth", "0.3", "--calib", "1,1,1,1"], "calibration comes from its IR streams"),
        (["--recording", "x.db3"], "give the range as --max-disparity PX or --min-depth METRES"),
        (["--recording", "x.db3", "--max-disparity", "64", "--min-depth", "0.3"], "(one of them)"),
        (["--recording", "x.db3", "--min-depth", "0.3", "--frames", "0"], "--frames must be at least 1, got 0"),
        (["--recording", "x.db3", "--min-depth", "0.3", "--exposure", "8000"], "a recording keeps its exposure"),
        (["--recording", "x.db3", "--min-depth", "0.3", "--threshold", "2"], "--threshold"),
    ],
)
def test_camera_argument_errors(capsys, tmp_path, args, message):
    code, err = run(capsys, *args, "--output", tmp_path / "out")
    assert code == 2 and len(err) == 1 and err[0].startswith("kstereo.refine: ") and message in err[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("flag", [["--frames", "2"], ["--min-depth", "0.3"], ["--view"], ["--rerun-save", "a.rrd"]])
def test_file_modes_refuse_camera_flags(capsys, tmp_path, flag):
    with pytest.raises(SystemExit) as info:
        refine_main(["l.png", "r.png", "--max-disparity", "16", "--output", str(tmp_path), *flag])
    assert info.value.code == 2 and "only with --realsense or --recording" in capsys.readouterr().err


def test_file_modes_still_require_max_disparity(capsys, tmp_path):
    with pytest.raises(SystemExit) as info:
        refine_main(["l.png", "r.png", "--output", str(tmp_path)])
    assert info.value.code == 2
    assert "the following arguments are required: --max-disparity" in capsys.readouterr().err


def test_camera_source_errors_are_one_line(rs, capsys, tmp_path, broken_recordings):
    cases = {
        tmp_path / "none.db3": "none.db3: recording not found",
        broken_recordings / "garbage.bag": "garbage.bag: cannot be read as a RealSense recording",
        broken_recordings / "ir1_only.db3": "ir1_only.db3: no IR 2 stream (has Infrared 1 Y8)",
        broken_recordings / "y16.db3": "y16.db3: IR at Y16 is the unrectified calibration format",
    }
    for path, message in cases.items():
        code, err = run(capsys, "--recording", path, "--min-depth", "0.3", "--output", tmp_path / "out")
        assert code == 2 and len(err) == 1 and message in err[0], err
    if not len(rs.context().query_devices()):
        code, err = run(capsys, "--realsense", "--min-depth", "0.3", "--output", tmp_path / "out")
        assert (code, err) == (2, ["kstereo.refine: no RealSense device is connected"])
    assert not (tmp_path / "out").exists()


def test_min_depth_beyond_the_frame(capsys, tmp_path, small_recording):
    code, err = run(capsys, "--recording", small_recording, "--min-depth", "0.001", "--output", tmp_path / "o")
    assert code == 2 and len(err) == 1 and "needs a range of 2999 px, not below the image width 64" in err[0]


@pytest.mark.slow
def test_recording_frames_and_calibration(capsys, tmp_path, small_recording, small_calibration):
    code = refine_main(
        ["--recording", str(small_recording), "--max-disparity", "8", "--frames", "2", "--output", str(tmp_path)]
    )
    assert code == 0 and "wrote 2 frames" in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.json", "frame_000000", "frame_000001"]
    record = json.loads((tmp_path / "calibration.json").read_text())
    assert record["frames"] == 2 and record["max_disparity"] == 8 and record["unit"] == "m"
    assert record["doffs"] == pytest.approx(small_calibration.doffs)
    assert record["baseline"] == pytest.approx(small_calibration.baseline, rel=1e-6)
    files = {p.name for p in (tmp_path / "frame_000001").iterdir()}
    assert {"disparity.pfm", "p_out.pfm", "disparity_semidense.pfm", "raw_disparity.pfm", "points.ply"} <= files


@pytest.mark.slow
def test_recording_to_metric_cloud(rendered, rendered_run):
    config, calibration, scenes = rendered
    output, _ = rendered_run
    record = json.loads((output / "calibration.json").read_text())
    assert record["max_disparity"] == 72  # ceil(430 px * 0.05 m / 0.3 m)
    assert record["frames"] == 2 and not (output / "frame_000002").exists()
    for index, scene in enumerate(scenes[:2]):
        folder = output / f"frame_{index:06d}"
        semi = read_pfm(folder / "disparity_semidense.pfm")
        z = read_ply_z(folder / "points.ply")
        validated = np.isfinite(semi)
        # every validated pixel, one point each, row-major; the selection re-decided on real scenes
        # (docs/results/real_scenes.md) keeps 26.7% of this render's first frame (over 30% before)
        assert z.size == validated.sum() > 0.25 * semi.size
        truth = scene["disparity"][0].numpy()[validated]
        known = np.isfinite(truth) & (truth > 0)
        true_z = config.focal * config.baseline / truth[known]
        assert np.median(np.abs(z[known] - true_z) / true_z) < 0.006  # measured 0.29% and 0.28%
