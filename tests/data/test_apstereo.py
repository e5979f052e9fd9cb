import shutil

import numpy as np
import pytest

from kstereo.data import ApStereoDataset, DataError, RenderConfig, write_pfm, write_split

CFG = RenderConfig(height=48, width=64, min_disparity=4, max_disparity=16, supersample=1)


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
