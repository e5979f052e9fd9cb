"""Adaptation: the pairs it reads, the records it prepares, what it trains, and the command."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from kstereo.adapt import main, parse
from kstereo.adaptation import (
    AdaptationModule,
    adapted_names,
    adapted_outputs,
    compose_config,
    prepare_record,
    read_ndisp,
    scene_pairs,
)
from kstereo.adaptation.data import _Bands
from kstereo.data.io import DataError, write_image
from kstereo.inference.pipeline import StereoPipeline
from kstereo.inference.weights import load_refiner, shipped_weights

SHIFT = 5.3


def textured_pair(shift: float = SHIFT, height: int = 48, width: int = 96, seed: int = 0):
    """A colour band-limited texture and the same ``shift`` px to the left: ``(1, 3, H, W)`` each."""
    g = torch.Generator().manual_seed(seed)
    freqs = torch.rand(16, generator=g) * 0.9 + 0.15
    slopes = torch.rand(16, generator=g) * 1.2 - 0.6
    phases = torch.rand(16, 3, generator=g) * 6.28
    y = torch.arange(height, dtype=torch.float64).view(-1, 1)
    x = torch.arange(width, dtype=torch.float64).view(1, -1)

    def texture(xs):
        channels = [0.5 + sum(torch.sin(freqs[i] * xs + slopes[i] * y + phases[i, c]) for i in range(16)) / 16
                    for c in range(3)]  # fmt: skip
        return torch.stack(channels)[None].clamp(0, 1).float()

    return texture(x), texture(x + shift)


def write_scene(root: Path, name: str, seed: int, range_file: str = "meta") -> Path:
    folder = root / name
    folder.mkdir(parents=True)
    left, right = textured_pair(seed=seed)
    write_image(folder / "left.png", left[0].permute(1, 2, 0).numpy())
    write_image(folder / "right.png", right[0].permute(1, 2, 0).numpy())
    if range_file == "meta":
        (folder / "meta.json").write_text(json.dumps({"ndisp": 16}))
    elif range_file == "calib":
        (folder / "calib.txt").write_text("width=96\nndisp=16\n")
    (folder / "gt.pfm").mkdir()  # a folder: any attempt to read ground truth would fail
    return folder


@pytest.fixture(scope="module")
def pipeline():
    torch.set_num_threads(1)
    return StereoPipeline.from_pretrained(max_disparity=16)


@pytest.fixture(scope="module")
def record(pipeline):
    left, right = textured_pair()
    return prepare_record(pipeline, left, right, "toy")


def test_scene_folders_give_their_range_and_no_ground_truth(tmp_path):
    write_scene(tmp_path, "a", 0, "meta")
    write_scene(tmp_path, "b", 1, "calib")
    specs = scene_pairs(tmp_path)
    assert [(s.name, s.max_disparity) for s in specs] == [("a", 16), ("b", 16)]
    assert [s.max_disparity for s in scene_pairs(tmp_path, max_disparity=12)] == [12, 12]
    assert read_ndisp(tmp_path / "b") == 16
    write_scene(tmp_path, "c", 2, "none")
    with pytest.raises(DataError, match="no ndisp"):
        scene_pairs(tmp_path)
    with pytest.raises(DataError, match="no scene folders"):
        scene_pairs(tmp_path / "a")


def test_prepared_record_is_what_the_pipeline_gives(pipeline, record):
    left, right = textured_pair()
    disparity, p_out = pipeline.predict(pipeline.match(left, right), everywhere=True)  # the record's is everywhere
    torch.testing.assert_close(record["d_raw"][None] + record["delta"][None], disparity, atol=1e-4, rtol=0)
    torch.testing.assert_close(record["p_out"][None], p_out, atol=1e-5, rtol=0)
    assert torch.equal(record["validated"][None], pipeline(left, right).validated)  # the map refines candidates
    assert record["lr_ok"].float().mean() > 0.5  # a clean shifted pair: the views agree almost everywhere


def test_adapted_outputs_are_the_adapted_pipelines(pipeline, record):
    refiner = copy.deepcopy(pipeline.refiner)
    with torch.no_grad():
        refiner.regression[-1].bias_mu.add_(0.3)
        refiner.regression[0].weight.mul_(1.1)
    disparity, p_out = adapted_outputs(record, refiner)
    adapted = StereoPipeline(refiner, 16)
    expected = adapted.predict(record["stage"], everywhere=True)
    torch.testing.assert_close(disparity, expected[0], atol=1e-4, rtol=0)
    torch.testing.assert_close(p_out, expected[1], atol=1e-5, rtol=0)
    assert not torch.allclose(p_out, record["p_out"][None])  # the |delta| term of the calibration moved it


def test_adapted_names_and_refusals(pipeline):
    names = adapted_names(pipeline.refiner, ["regression"])
    assert names and all(n.startswith("regression.") and not n.endswith("_rho") for n in names)
    with pytest.raises(ValueError, match="no refiner parameters"):
        adapted_names(pipeline.refiner, ["nothing"])


def test_the_photometric_objective_removes_a_bias(pipeline, record):
    biased = copy.deepcopy(pipeline.refiner)
    with torch.no_grad():
        biased.regression[-1].bias_mu.add_(0.4)  # every correction 0.4 px too large
    module = AdaptationModule(biased, lr=1e-2, pull_weight=0.0)
    frozen = {n: p.clone() for n, p in module.refiner.named_parameters() if n not in module.names}
    disparity, _ = adapted_outputs(record, module.refiner)
    inner = (slice(None), slice(None), slice(8, -8), slice(16, -8))
    before = float((disparity[inner] - SHIFT).mean())
    optimiser = module.configure_optimizers()
    bands = _Bands([record], rows=24, bands=2, steps=60, seed=0)
    for batch in bands:
        loss = module.training_step(batch, 0)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    disparity, _ = adapted_outputs(record, module.refiner)
    after = float((disparity[inner] - SHIFT).mean())
    assert before > 0.3 and abs(after) < 0.5 * abs(before), (before, after)
    for name, param in module.refiner.named_parameters():
        if name in frozen:
            assert torch.equal(param, frozen[name]), name


def test_parse_splits_overrides():
    args, overrides = parse(["a", "b", "--output", "o", "data.steps=2", "--fresh"])
    assert args.inputs == ["a", "b"] and overrides == ["data.steps=2"] and args.fresh


def test_config_composes_and_refuses_unknown_keys():
    cfg = compose_config(["adapt.lr=0.01"])
    assert cfg.adapt.lr == 0.01 and cfg.adapt.interpolation == "lanczos"
    assert main(["x", "--output", "o", "adapt.bogus_key=1"]) == 2


def test_command_writes_loadable_weights_and_resumes(tmp_path, capsys):
    root = tmp_path / "scenes"
    write_scene(root, "one", 0)
    write_scene(root, "two", 1, "calib")
    out = tmp_path / "run"
    small = ["data.steps=2", "data.rows=16", "--threads", "1"]
    assert main([str(root), "--output", str(out), "trainer.max_epochs=1", *small]) == 0
    for name in ("refiner.pt", "report.md", "learning_curves.png", "summary.json"):
        assert (out / name).is_file(), name
    refiner, config = load_refiner(out / "refiner.pt")
    shipped, _ = load_refiner(shipped_weights())
    changed = [n for n, p in refiner.state_dict().items() if not torch.equal(p, shipped.state_dict()[n])]
    assert changed and all(n.startswith("regression.") for n in changed)
    assert config["window"] == 7 and config["adapted_on"] == ["one", "two"]
    assert refiner.head.calibration == shipped.head.calibration
    summary = json.loads((out / "summary.json").read_text())
    assert summary["epochs"] == 1 and math.isfinite(summary["after"]["photometric"])
    report = (out / "report.md").read_text()
    assert "| one |" in report and "before" in report
    # the same command with a longer schedule resumes from the checkpoint
    assert main([str(root), "--output", str(out), "trainer.max_epochs=2", *small]) == 0
    assert "resuming from" in capsys.readouterr().err
    assert json.loads((out / "summary.json").read_text())["epochs"] == 2
    assert len([line for line in (out / "adapt.log").read_text().splitlines() if line.startswith("epoch")]) == 2
    # refine reads the adapted weights
    from kstereo.refine import main as refine_main

    scene = root / "one"
    args = [str(scene / "left.png"), str(scene / "right.png"), "--max-disparity", "16", "--output",
            str(tmp_path / "refined"), "--checkpoint", str(out / "refiner.pt")]  # fmt: skip
    assert refine_main(args) == 0


def test_command_refuses_bad_inputs(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main([str(tmp_path / "empty"), "--output", str(tmp_path / "o")]) == 2
    assert "no scene folders" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--output", str(tmp_path / "o")])  # no pairs at all
    with pytest.raises(SystemExit):
        main(["a", "--pairs", "list.txt", "--output", str(tmp_path / "o")])  # two sources


REAL = Path(__file__).resolve().parents[3] / "shared" / "real" / "unlabelled"


@pytest.mark.slow
@pytest.mark.skipif(not REAL.is_dir(), reason="shared/real is not on this machine")
def test_adapts_on_a_few_real_unlabelled_pairs(tmp_path):
    root = tmp_path / "few"
    root.mkdir()
    for name in ("australia", "bicycle2"):
        (root / name).symlink_to(REAL / name)
    out = tmp_path / "run"
    assert main([str(root), "--output", str(out), "trainer.max_epochs=1", "data.steps=4", "--threads", "1"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    before, after = summary["before"], summary["after"]
    assert summary["pairs"] == 2
    assert after["photometric"] <= before["photometric"]  # the objective it trains, on whole frames
    assert abs(after["density"] - before["density"]) < 0.01
    load_refiner(out / "refiner.pt")


def test_adapts_on_a_software_device_recording(tmp_path):
    from kstereo.sources import import_realsense

    try:
        import_realsense()
    except ImportError as err:
        pytest.skip(f"pyrealsense2 cannot be imported: {err}")
    from kstereo.inference.geometry import StereoCalibration
    from kstereo.sources import write_recording

    frames = []
    for seed in (0, 1):
        left, right = textured_pair(height=48, width=96, seed=seed)
        frames.append((left[0].mean(0), right[0].mean(0)))
    path = tmp_path / "pairs.db3"
    calibration = StereoCalibration(80.0, 0.05, 47.5, 23.5)
    assert write_recording(path, frames, calibration) == 2
    out = tmp_path / "run"
    args = ["--recording", str(path), "--max-disparity", "16", "--output", str(out), "trainer.max_epochs=1",
            "data.steps=2", "data.rows=16", "--threads", "1"]  # fmt: skip
    assert main(args) == 0
    assert json.loads((out / "summary.json").read_text())["pairs"] == 2
    load_refiner(out / "refiner.pt")


def test_bands_are_reproducible_per_epoch(record):
    first = [b["d_raw"].sum() for b in _Bands([record], 16, 2, 3, seed=0)]
    again = [b["d_raw"].sum() for b in _Bands([record], 16, 2, 3, seed=0)]
    later = _Bands([record], 16, 2, 3, seed=0)
    later.epoch = 1
    assert first == again and first != [b["d_raw"].sum() for b in later]
    assert np.all([b.shape[-2] == 16 for b in (x["left"] for x in _Bands([record], 16, 2, 1, 0))])
