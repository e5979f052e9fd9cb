import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from kstereo.data.io import read_pfm, write_image


def refine(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "kstereo.refine", *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=300
    )


def test_refine_cli_writes_outputs(weights, pair, tmp_path):
    folder, scene = pair
    out = refine(
        folder / "left.png",
        folder / "right.png",
        "--max-disparity",
        24,
        "--output",
        tmp_path / "res",
        "--checkpoint",
        weights,
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    for name in (
        "disparity.pfm",
        "p_out.pfm",
        "disparity_semidense.pfm",
        "raw_disparity.pfm",
        "disparity.png",
        "p_out.png",
    ):
        assert (tmp_path / "res" / name).is_file(), name
    disp = read_pfm(tmp_path / "res" / "disparity.pfm")
    semi = read_pfm(tmp_path / "res" / "disparity_semidense.pfm")
    p_out = read_pfm(tmp_path / "res" / "p_out.pfm")
    assert disp.shape == (60, 96) and np.isfinite(disp).all()
    # validated: p_out <= threshold, and away from the raw map's steps (StereoPipeline.discontinuity_margin)
    assert np.isinf(semi[p_out > 0.05]).all() and np.isfinite(semi).any()
    np.testing.assert_array_equal(semi[np.isfinite(semi)], disp[np.isfinite(semi)])


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda f, t: (f / "left.png", f / "missing.png", 24, t / "o"), "missing.png: image file not found"),
        (lambda f, t: (f / "left.png", f / "right.png", 500, t / "o"), "smaller than the image width"),
    ],
)
def test_refine_cli_errors(weights, pair, tmp_path, make, match):
    folder, _ = pair
    left, right, dmax, output = make(folder, tmp_path)
    out = refine(left, right, "--max-disparity", dmax, "--output", output, "--checkpoint", weights, cwd=tmp_path)
    assert out.returncode != 0 and match in out.stderr and "Traceback" not in out.stderr
    assert not output.exists()  # nothing half-written


def test_refine_cli_size_mismatch(weights, pair, tmp_path):
    folder, scene = pair
    write_image(tmp_path / "small.png", scene["right"][0, :, :50].numpy())
    out = refine(
        folder / "left.png",
        tmp_path / "small.png",
        "--max-disparity",
        24,
        "--output",
        tmp_path / "o",
        "--checkpoint",
        weights,
        cwd=tmp_path,
    )
    assert out.returncode == 2 and "differ" in out.stderr and not (tmp_path / "o").exists()


# -- refine CLI in process: point clouds, many pairs, unwritable output ---------------------------
def refine_main(*args):
    from kstereo.refine import main

    return main([str(a) for a in args])


def test_refine_calib_writes_validated_points(weights, pair, tmp_path, capsys):
    from test_geometry import read_ply

    folder, _ = pair
    code = refine_main(
        folder / "left.png", folder / "right.png", "--max-disparity", 24, "--output", tmp_path / "o",
        "--checkpoint", weights, "--threshold", 1.0, "--calib", "87,0.1,48,30",
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    semi = read_pfm(tmp_path / "o" / "disparity_semidense.pfm")
    vertices = read_ply(tmp_path / "o" / "points.ply")
    keep = np.isfinite(semi) & (semi > 0)
    assert len(vertices) == keep.sum() > 0
    d = semi[keep]  # points come in raster order
    ys, xs = np.nonzero(keep)
    far = d > 0.1  # Kornia's depth adds 1e-8 to d: compare where that is below float rounding
    np.testing.assert_allclose(vertices["z"][far], 87 * 0.1 / d[far], rtol=1e-5)
    np.testing.assert_allclose(vertices["x"][far], (xs[far] - 48) * vertices["z"][far] / 87, rtol=1e-5, atol=1e-6)
    assert f"{keep.sum()} points" in capsys.readouterr().out


def test_refine_folders_with_progress(weights, pair, tmp_path, capsys):
    folder, scene = pair
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
        for name in ("a.png", "b.png"):
            (tmp_path / side / name).write_bytes((folder / f"{side}.png").read_bytes())
    code = refine_main(tmp_path / "left", tmp_path / "right", "--max-disparity", 24, "--output", tmp_path / "out",
                       "--checkpoint", weights, "--tile", 32)  # fmt: skip
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "refining" in captured.err and "wrote 2 of 2 pairs" in captured.out
    a, b = (read_pfm(tmp_path / "out" / n / "disparity.pfm") for n in ("a", "b"))
    np.testing.assert_array_equal(a, b)
    # tiles give the whole-frame result
    assert refine_main(folder / "left.png", folder / "right.png", "--max-disparity", 24, "--output",
                       tmp_path / "whole", "--checkpoint", weights) == 0  # fmt: skip
    np.testing.assert_allclose(a, read_pfm(tmp_path / "whole" / "disparity.pfm"), atol=1e-4)


def test_refine_folder_mismatch_names_the_file(weights, pair, tmp_path, capsys):
    folder, _ = pair
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
    (tmp_path / "left" / "a.png").write_bytes((folder / "left.png").read_bytes())
    code = refine_main(tmp_path / "left", tmp_path / "right", "--max-disparity", 24, "--output", tmp_path / "out",
                       "--checkpoint", weights)  # fmt: skip
    assert code == 2 and "no right image for a.png" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_refine_list_goes_on_after_a_bad_pair(weights, pair, tmp_path, capsys):
    folder, _ = pair
    listing = tmp_path / "pairs.txt"
    listing.write_text(
        f"# left right name\n{folder / 'left.png'} {folder / 'right.png'} good\n"
        f"{folder / 'left.png'} missing.png broken\n"
    )
    code = refine_main("--pairs", listing, "--max-disparity", 24, "--output", tmp_path / "out", "--checkpoint", weights)
    err = capsys.readouterr().err
    assert (
        code == 2 and "broken: " in err and "missing.png: image file not found" in err and "1 of 2 pairs failed" in err
    )
    assert (tmp_path / "out" / "good" / "disparity.pfm").is_file()
    assert not (tmp_path / "out" / "broken").exists()
    # no staging folder left; the run's records: one summary line per complete pair, the failure with its reason
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["failures.txt", "good", "summary.jsonl"]
    assert (tmp_path / "out" / "failures.txt").read_text().startswith("broken: ")
    assert [json.loads(line)["name"] for line in (tmp_path / "out" / "summary.jsonl").read_text().splitlines()] == [
        "good"
    ]


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--calib", "87,0.1"], "--calib must be"),
        (["--device", "cuda:3"], "no CUDA device"),
        (["--tile", "20"], "tile must be a positive multiple of 16"),
        (["--pairs", "nowhere.txt"], "give either LEFT RIGHT or --pairs"),
        (["--propagation", "-2"], "propagation must be >= 0"),
        (["--min-peak-margin", "-1"], "min_peak_margin must be >= 0"),
    ],
)
def test_refine_bad_options(weights, pair, tmp_path, capsys, extra, match):
    if "cuda" in extra[1] and torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    folder, _ = pair
    code = refine_main(folder / "left.png", folder / "right.png", "--max-disparity", 24, "--output", tmp_path / "o",
                       "--checkpoint", weights, *extra)  # fmt: skip
    assert code == 2 and match in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_refine_output_that_cannot_be_written(weights, pair, tmp_path, capsys):
    folder, _ = pair
    (tmp_path / "file").write_text("not a folder")
    code = refine_main(folder / "left.png", folder / "right.png", "--max-disparity", 24, "--output",
                       tmp_path / "file" / "o", "--checkpoint", weights)  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "file" in err and len(err.strip().splitlines()) == 1


def _nan_tiff(path, scene):
    import tifffile

    image = scene["left"][0].numpy().copy()
    image[10, 10] = np.nan
    tifffile.imwrite(path, image)


@pytest.mark.parametrize(
    ("make_left", "match"),
    [
        (lambda p, s: p.write_bytes(b""), "cannot decode image"),
        (lambda p, s: __import__("tifffile").imwrite(p, np.zeros((0, 96), np.float32)), "empty image"),
        (_nan_tiff, "must hold finite values"),
    ],
    ids=["zero-byte file", "0-row image", "NaN pixel"],
)
def test_refine_unusable_images(weights, pair, tmp_path, capsys, make_left, match):
    folder, scene = pair
    left = tmp_path / "left.tif"
    make_left(left, scene)
    right = tmp_path / "right.tif"
    __import__("tifffile").imwrite(right, scene["right"][0].numpy())
    code = refine_main(left, right, "--max-disparity", 24, "--output", tmp_path / "o", "--checkpoint", weights)
    err = capsys.readouterr().err
    assert code == 2 and match in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def test_refine_a_checkpoint_that_is_random_bytes(pair, tmp_path, capsys):
    folder, _ = pair
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(bytes((i * 131 + 7) % 256 for i in range(4096)))
    code = refine_main(folder / "left.png", folder / "right.png", "--max-disparity", 24, "--output", tmp_path / "o",
                       "--checkpoint", bad)  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "bad.ckpt: not a checkpoint" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def test_refine_with_propagation(weights, pair, tmp_path, capsys):
    folder, _ = pair
    code = refine_main(folder / "left.png", folder / "right.png", "--max-disparity", 24, "--output", tmp_path / "p",
                       "--checkpoint", weights, "--propagation", 2)  # fmt: skip
    assert code == 0, capsys.readouterr().err
    assert (tmp_path / "p" / "disparity_semidense.pfm").is_file()


def test_refine_full_search_check_is_on_by_default_and_can_be_switched_off(weights, pair, tmp_path, capsys):
    folder, _ = pair
    maps = {}
    for name, extra in (("on", []), ("off", ["--min-full-search-margin", "off"])):
        code = refine_main(folder / "left.png", folder / "right.png", "--max-disparity", 24, "--output",
                           tmp_path / name, "--checkpoint", weights, *extra)  # fmt: skip
        assert code == 0, capsys.readouterr().err
        maps[name] = np.isfinite(read_pfm(tmp_path / name / "disparity_semidense.pfm"))
    assert (maps["on"] <= maps["off"]).all()  # the check only refuses pixels
    with pytest.raises(SystemExit) as stop:  # argparse rejects it before anything runs
        refine_main(folder / "left.png", folder / "right.png", "--max-disparity", 24, "--output", tmp_path / "x",
                    "--checkpoint", weights, "--min-full-search-margin", "5")  # fmt: skip
    assert stop.value.code == 2 and "must be in [-2, 2]" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
