import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch

from kstereo.data import ApStereoDataset, DataError, RenderConfig, render_scene, write_image, write_pfm, write_split
from kstereo.data.apstereo import holdout_names, scene_of

CFG = RenderConfig(height=48, width=64, min_disparity=4, max_disparity=16, supersample=1)
# the real set's layout: training/ and test/, JPEG frames, left and right disparities, no masks
REAL_LAYOUT = {"training": {"kitchen": 2, "office": 2, "attic": 1}, "test": {"garage": 2}}


def write_real_layout(root, layout=REAL_LAYOUT, config=CFG):
    """A tiny Active-Passive SimStereo folder as the real set has it: ``<scene>_<n>_{left,right}.jpg``."""
    seed = 0
    for split, scenes in layout.items():
        folders = {k: root / split / k for k in ("nirColormanaged", "rgbColormanaged", "pfmDisp")}
        for folder in folders.values():
            folder.mkdir(parents=True)
        for scene, frames in scenes.items():
            for n in range(frames):
                views, name, seed = render_scene(seed, config), f"{scene}_{n}", seed + 1
                for side in ("left", "right"):
                    write_image(folders["nirColormanaged"] / f"{name}_{side}.jpg", views[side][0].numpy())
                    write_image(
                        folders["rgbColormanaged"] / f"{name}_{side}.jpg", views[f"{side}_rgb"].permute(1, 2, 0).numpy()
                    )
                write_pfm(folders["pfmDisp"] / f"{name}_left.pfm", views["disparity"][0].numpy())
                write_pfm(folders["pfmDisp"] / f"{name}_right.pfm", views["disparity_right"][0].numpy())
    return root


@pytest.fixture(scope="module")
def real_root(tmp_path_factory):
    return write_real_layout(tmp_path_factory.mktemp("apss_real"))


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("aps")
    write_split(root, 2, "training", config=CFG, progress=False)
    return root


def test_layout_and_items(dataset_root):
    ds = ApStereoDataset(dataset_root, "training")
    assert len(ds) == 2
    item = ds[0]
    assert item["left"].shape == item["right"].shape == item["disparity"].shape == (1, 48, 64)
    assert item["occlusion"].dtype.is_floating_point is False
    rgb = ApStereoDataset(dataset_root, "training", modality="rgb")[0]
    assert rgb["left"].shape == (3, 48, 64)


def test_rewrite_is_idempotent(dataset_root):
    assert write_split(dataset_root, 2, "training", config=CFG, progress=False) == [
        p[0] for p in ApStereoDataset(dataset_root).items
    ]


def test_errors(dataset_root, tmp_path):
    with pytest.raises(DataError, match="split folder not found"):
        ApStereoDataset(tmp_path, "training")
    broken = tmp_path / "copy"
    shutil.copytree(dataset_root, broken)
    name = ApStereoDataset(broken).items[0][0]
    (broken / "training" / "nirColormanaged" / f"{name}_right.png").unlink()
    with pytest.raises(DataError, match="right frame missing"):
        ApStereoDataset(broken)
    shutil.rmtree(broken)
    shutil.copytree(dataset_root, broken)
    write_pfm(broken / "training" / "pfmDisp" / f"{name}_left.pfm", np.zeros((10, 10), np.float32))
    with pytest.raises(DataError, match="does not match"):
        ApStereoDataset(broken)[0]


def test_real_layout_reads_jpeg_frames_without_masks(real_root):
    train, test = ApStereoDataset(real_root, "training"), ApStereoDataset(real_root, "test", modality="rgb")
    assert [it[0] for it in train.items] == ["attic_0", "kitchen_0", "kitchen_1", "office_0", "office_1"]
    item = train[1]
    assert item["left"].shape == (1, 48, 64) and "occlusion" not in item
    assert torch.isfinite(item["disparity"]).float().mean() > 0.9
    assert len(test) == 2 and test[0]["left"].shape == (3, 48, 64)
    with pytest.raises(DataError, match="validation: split folder not found"):
        ApStereoDataset(real_root, "validation")


def test_holdout_takes_whole_scenes_by_name():
    names = [f"{scene}_{n}" for scene in ("kitchen", "office", "attic", "garage") for n in range(3)]
    held = holdout_names(names, 4)
    assert len(held) == 6 and len({scene_of(n) for n in held}) == 2  # two whole scenes
    assert holdout_names(sorted(names, reverse=True), 4) == held
    one_scene = ["shot_0", "shot_1", "shot_2"]
    assert len(holdout_names(one_scene, 1)) == 1  # a single scene: frames are held out
    with pytest.raises(ValueError, match="leaves none of the 3 training frames"):
        holdout_names(one_scene, 3)
    with pytest.raises(ValueError, match="at least 1"):
        holdout_names(names, 0)


def _names(data):
    """Frame names of a MatchedCache or of the RandomCrops drawn from one."""
    if hasattr(data, "records"):
        return sorted({record["name"] for record in data.records})
    return [item[0] for item in data.dataset.items]


def _module(root, cache, **settings):
    from kstereo.data.datamodule import StereoDataModule

    sizes = dict(max_disparity=24, levels=2, crop=32, batch_size=2, samples_per_epoch=4, val_scenes=1)
    return StereoDataModule(root=str(root), cache_dir=str(cache), **{**sizes, **settings})


def test_data_module_validation_on_the_real_layout(real_root, tmp_path):
    dm = _module(real_root, tmp_path)  # auto: no validation/ here, so scenes of training/ are held out
    dm.setup("fit")
    held, trained = _names(dm.val_cache), _names(dm.train_crops)
    assert held == holdout_names(_names(dm.train_crops) + held, 1) and not set(held) & set(trained)
    assert sorted(held + trained) == [it[0] for it in ApStereoDataset(real_root).items]
    on_test = _module(real_root, tmp_path, val_split="test")
    on_test.setup("fit")
    assert _names(on_test.val_cache) == ["garage_0", "garage_1"] and len(_names(on_test.train_crops)) == 5
    with pytest.raises(DataError, match="data.val_split=validation: .* not found"):
        _module(real_root, tmp_path, val_split="validation").setup("fit")
    with pytest.raises(DataError, match="leaves none of the 5 training frames"):
        _module(real_root, tmp_path, val_scenes=5).setup("fit")


def test_data_module_auto_prefers_a_validation_folder(dataset_root, tmp_path):
    root = tmp_path / "with_validation"
    shutil.copytree(dataset_root, root)
    write_split(root, 1, "validation", config=CFG, progress=False)
    dm = _module(root, tmp_path / "cache")
    dm.setup("fit")
    assert _names(dm.val_cache) == ["scene1000000_0"] and len(_names(dm.train_crops)) == 2


def run_module(module, *args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", module, *map(str, args)], capture_output=True, text=True, timeout=timeout
    )


@pytest.mark.slow  # about 8 s: a Hydra run of one epoch in a subprocess
def test_train_cli_on_the_real_layout(real_root, tmp_path):
    out = run_module(
        "kstereo.train", "+experiment=apstereo", f"data.root={real_root}", f"data.cache_dir={tmp_path / 'cache'}",
        "data.max_disparity=24", "data.levels=2", "data.crop=32", "data.batch_size=2", "data.samples_per_epoch=4",
        "data.val_scenes=1", "trainer.max_epochs=1", "trainer.enable_progress_bar=false",
        f"hydra.run.dir={tmp_path / 'run'}",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert (tmp_path / "run" / "checkpoints" / "last.ckpt").is_file()
    log = (tmp_path / "run" / "run.log").read_text()
    assert "held out of" in log and "epoch 0/0" in log


@pytest.mark.slow  # three evaluation runs in subprocesses, about 20 s
def test_evaluate_cli_on_the_real_layout(real_root, tmp_path):
    from kstereo.models import BayesianRefiner

    weights = tmp_path / "w.pt"
    torch.save({"model": {"radius": 3}, "state_dict": BayesianRefiner().state_dict()}, weights)
    common = ("--dataset", "apss", "--root", real_root, "--max-disparity", 24, "--checkpoint", f"refiner={weights}")
    out = run_module("kstereo.evaluate", *common, "--output", tmp_path / "nir")
    assert out.returncode == 0, out.stderr[-3000:]
    results = json.loads((tmp_path / "nir" / "results.json").read_text())
    assert [row["name"] for row in results["per_image"]["refiner"]] == ["garage_0", "garage_1"]
    assert "test split" in (tmp_path / "nir" / "results.md").read_text()
    out = run_module(
        "kstereo.evaluate", *common, "--split", "training", "--modality", "rgb", "--output", tmp_path / "rgb"
    )
    assert out.returncode == 0, out.stderr[-3000:]
    rgb = json.loads((tmp_path / "rgb" / "results.json").read_text())
    assert len(rgb["per_image"]["refiner"]) == 5 and "passive RGB" in (tmp_path / "rgb" / "results.md").read_text()
    out = run_module("kstereo.evaluate", *common[:4], "--split", "validation", "--output", tmp_path / "x")
    assert out.returncode == 2 and "split folder not found" in out.stderr and "Traceback" not in out.stderr
