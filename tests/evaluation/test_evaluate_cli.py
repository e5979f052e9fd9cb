import json
import subprocess
import sys

import pytest
import torch

from kstereo.models import BayesianRefiner


def evaluate(*args):
    return subprocess.run(
        [sys.executable, "-m", "kstereo.evaluate", *map(str, args)], capture_output=True, text=True, timeout=300
    )


@pytest.fixture
def weights(tmp_path):
    path = tmp_path / "w.pt"
    torch.save({"model": {"radius": 3}, "state_dict": BayesianRefiner().state_dict()}, path)
    return path


@pytest.mark.slow  # an evaluation run in a subprocess
def test_evaluate_cli_on_a_tiny_rendered_split(tmp_path, weights):
    out = evaluate(
        "--dataset", "rendered", "--count", 1, "--height", 96, "--width", 128, "--max-disparity", 40,
        "--checkpoint", f"refiner={weights}", "--output", tmp_path / "e",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    results = json.loads((tmp_path / "e" / "results.json").read_text())
    methods = results["methods"]
    for name in ("integer ZNCC", "cost interp. (parabola)", "image interp.", "refiner"):
        assert name in methods and methods[name]["pixels"] > 0
    # sub-pixel baselines beat the integer disparity on all pixels
    assert methods["cost interp. (parabola)"]["bad0.5_all"] <= methods["integer ZNCC"]["bad0.5_all"]
    assert "p_out" in results["sparsification"]["refiner"]
    assert (tmp_path / "e" / "results.md").is_file()
    assert any(p.name.startswith("sparsification") for p in (tmp_path / "e").iterdir())
    generalisation = results["generalisation"]["refiner"]
    for key in ("gross1_validated", "gross2_validated", "subpixel_gain", "ause", "ece"):
        assert key in generalisation
    assert 0 <= generalisation["ece"] <= 1 and generalisation["gross2_validated"] <= generalisation["gross1_validated"]
    assert sum(b[2] for b in results["calibration"]["refiner"]["bins"]) == methods["refiner"]["pixels"]
    assert [row["name"] for row in results["per_image"]["refiner"]] == ["active_2000000"]
    assert results["per_image_methods"]["integer ZNCC"][0]["mae_all"] == methods["integer ZNCC"]["mae_all"]
    figures = ("reliability_refiner.png", "per_image_refiner.png", "inlier_proportion_refiner.png")
    for figure in (*figures, "maps_active_2000000.png"):
        assert (tmp_path / "e" / figure).is_file(), figure


def test_evaluate_cli_bad_checkpoint(tmp_path):
    out = evaluate("--checkpoint", f"x={tmp_path / 'none.pt'}", "--output", tmp_path / "e")
    assert out.returncode == 2 and "not found" in out.stderr and "Traceback" not in out.stderr


def test_evaluate_cli_checkpoint_that_is_random_bytes(tmp_path):
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(bytes((i * 131 + 7) % 256 for i in range(4096)))
    out = evaluate("--checkpoint", f"x={bad}", "--output", tmp_path / "e")
    assert out.returncode == 2 and "bad.ckpt: not a checkpoint" in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and not (tmp_path / "e").exists()


@pytest.mark.slow  # every profile and Motorcycle, in a subprocess
def test_evaluate_cli_domain_matrix(tmp_path, weights):
    out = evaluate(
        "--dataset", "domains", "--count", 1, "--height", 64, "--width", 96, "--max-disparity", 24,
        "--checkpoint", f"refiner={weights}", "--output", tmp_path / "d",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    table = (tmp_path / "d" / "domains.md").read_text()
    for dataset in ("active", "sparse", "ambient", "passive", "lowlight", "motorcycle"):
        assert f"| {dataset} |" in table and (tmp_path / "d" / dataset / "results.json").is_file()
    rows = json.loads((tmp_path / "d" / "domains.json").read_text())
    assert set(rows["passive"]["refiner"]) >= {"mae_validated", "gross1_validated", "ece", "subpixel_gain"}
    within = json.loads((tmp_path / "d" / "domains_in_range.json").read_text())
    assert set(within["beyond_range_share"]) == set(rows) and set(within["active"]) == {"refiner"}
    assert "## Ground truth within the search range" in table
    budget = table[table.index("## Where the validated MAE comes from") :]
    assert "| motorcycle | " in budget and "MAE within 1 px" in budget


@pytest.mark.slow  # every validation profile
def test_domain_matrix_on_the_validation_split(tmp_path, weights):
    """The matrix to choose on: every profile's validation scenes and the training mixture's, no
    Motorcycle (a test scene); other split names are refused."""
    from kstereo.evaluation.domains import domain_matrix
    from kstereo.inference import StereoPipeline

    refiners = {"refiner": StereoPipeline.from_checkpoint(weights, 16)}
    size = {"count": 1, "height": 48, "width": 72, "progress": False}
    path = domain_matrix(refiners, tmp_path / "v", profiles=("passive",), split="validation", **size)
    rows = json.loads((tmp_path / "v" / "domains.json").read_text())
    assert list(rows) == ["passive", "randomised"] and "1 validation scenes each" in path.read_text()
    report = (tmp_path / "v" / "passive" / "results.json").read_text()
    assert "passive_2300000" not in report and "passive_1300000" in report  # the validation seeds
    with pytest.raises(ValueError, match="split must be 'test' or 'validation'"):
        domain_matrix(refiners, tmp_path / "t", profiles=("passive",), split="training", **size)


@pytest.mark.slow  # an evaluation run in a subprocess
def test_evaluate_cli_with_propagation(tmp_path, weights):
    out = evaluate(
        "--dataset", "rendered", "--count", 1, "--height", 96, "--width", 128, "--max-disparity", 40,
        "--checkpoint", f"refiner={weights}", "--output", tmp_path / "e", "--propagation", 2,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert json.loads((tmp_path / "e" / "results.json").read_text())["methods"]["refiner"]["pixels"] > 0
    bad = evaluate("--dataset", "rendered", "--propagation", -1, "--output", tmp_path / "b")
    assert bad.returncode != 0 and "--propagation must be >= 0" in bad.stderr
    bad = evaluate("--dataset", "rendered", "--min-peak-margin", -0.5, "--output", tmp_path / "b")
    assert bad.returncode != 0 and "--min-peak-margin must be >= 0" in bad.stderr


def test_cli_defaults_are_the_library_constant():
    from kstereo.evaluate import _parser
    from kstereo.inference.pipeline import selection_from_args
    from kstereo.inference.selection import Selection
    from kstereo.refine import _parser as refine_parser

    for args in (_parser().parse_args([]), refine_parser().parse_args(["l.png", "r.png", "--output", "o"])):
        assert selection_from_args(args) == Selection()


def test_full_search_check_can_be_switched_off_and_rejects_bad_margins(capsys):
    from kstereo.evaluate import _parser

    assert _parser().parse_args(["--min-full-search-margin", "off"]).min_full_search_margin is None
    assert _parser().parse_args(["--min-full-search-margin", "0.05"]).min_full_search_margin == 0.05
    for bad, message in (("3", "must be in [-2, 2]"), ("abc", "or 'off'")):
        with pytest.raises(SystemExit):
            _parser().parse_args(["--min-full-search-margin", bad])
        assert message in capsys.readouterr().err
    assert _parser().parse_args(["--full-search-reach", "3"]).full_search_reach == 3
    for bad, message in (("-1", "at least 0 px"), ("2.5", "whole number of pixels")):
        with pytest.raises(SystemExit):
            _parser().parse_args(["--full-search-reach", bad])
        assert message in capsys.readouterr().err
    from kstereo.evaluate import main

    with pytest.raises(SystemExit):  # a reach without the check it reaches from
        main(["--full-search-reach", "3", "--min-full-search-margin", "off"])
    assert "--full-search-reach needs the full-search check" in capsys.readouterr().err
