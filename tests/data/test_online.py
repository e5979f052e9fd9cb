import pytest
import torch

from kstereo.data.augment import PhotometricJitter
from kstereo.data.cache import RandomCrops, draw_crop, match_item
from kstereo.data.datamodule import StereoDataModule
from kstereo.data.online import OnlineJitterCrops
from kstereo.data.render import RenderConfig, render_scene
from kstereo.matching import HierarchicalZNCCMatcher

MATCHER = HierarchicalZNCCMatcher(24, levels=2)


@pytest.fixture(scope="module")
def scenes():
    cfg = RenderConfig(height=64, width=128, min_disparity=4, max_disparity=20, supersample=1)
    return [{**render_scene(seed, cfg), "name": f"s{seed}"} for seed in (1, 2)]


def crops(scenes, share, **kwargs):
    return OnlineJitterCrops(scenes, MATCHER, PhotometricJitter(), crop=32, samples=8, jitter_share=share, **kwargs)


def test_unjittered_crops_equal_the_whole_frame_match(scenes):
    # the strip holds everything the crop's matches depend on: the same raw disparity as
    # matching the whole frame, up to float ties (the strip is centred on its own mean)
    online = crops(scenes, 0.0)
    frames = [match_item(s, MATCHER) for s in scenes]
    for index in range(len(online)):
        record = online[index]
        _, frame, y, x = draw_crop(online.seed, 0, index, frames, "d_raw", 32)
        want = frame["d_raw"][..., y : y + 32, x : x + 32].float()
        assert (record["d_raw"] == want).float().mean() > 0.99
        assert torch.equal(record["disparity"], frame["disparity"][..., y : y + 32, x : x + 32])


def test_jitter_changes_the_match_and_a_seed_repeats_it(scenes):
    plain, jittered = crops(scenes, 0.0), crops(scenes, 1.0, cues=True)
    a, b = plain[3], jittered[3]
    assert set(b) == set(a) | {"cues"} and b["cues"].shape == (6, 32, 32)
    assert not torch.equal(a["cost_volume"], b["cost_volume"])
    assert torch.equal(b["cost_volume"], crops(scenes, 1.0, cues=True)[3]["cost_volume"])
    jittered.set_epoch(1)
    assert not torch.equal(b["cost_volume"], jittered[3]["cost_volume"])  # a new epoch, new crops


def test_the_global_generator_is_left_alone(scenes):
    torch.manual_seed(5)
    want = torch.rand(3)
    torch.manual_seed(5)
    crops(scenes, 1.0)[0]
    assert torch.equal(torch.rand(3), want)


def test_records_look_like_the_cached_crops(scenes, tmp_path):
    from kstereo.data.cache import MatchedCache

    cached = RandomCrops(MatchedCache(scenes, MATCHER, tmp_path, progress=False), 32, 4)
    online = crops(scenes, 0.5)
    for key, value in cached[0].items():
        assert online[0][key].shape == value.shape and online[0][key].dtype == value.dtype, key


def test_exceptions(scenes):
    with pytest.raises(ValueError, match="jitter_share"):
        crops(scenes, 1.5)
    with pytest.raises(ValueError, match="larger than the images"):
        OnlineJitterCrops(scenes, MATCHER, PhotometricJitter(), crop=100, samples=2)
    with pytest.raises(ValueError, match="no items"):
        OnlineJitterCrops([], MATCHER, PhotometricJitter(), crop=16, samples=2)
    with pytest.raises(ValueError, match="data.jitter must be"):
        StereoDataModule(jitter="sometimes")
    with pytest.raises(ValueError, match="data.variants >= 2"):
        StereoDataModule(jitter="online")


@pytest.mark.slow  # a training run
def test_the_data_module_trains_on_online_crops(tmp_path):
    dm = StereoDataModule(
        cache_dir=tmp_path, train_scenes=2, val_scenes=1, height=48, width=96, max_disparity=24, levels=2,
        crop=32, batch_size=2, samples_per_epoch=4, variants=2, jitter="online", cues=True,
    )  # fmt: skip
    dm.prepare_data()
    dm.setup("fit")
    assert isinstance(dm.train_crops, OnlineJitterCrops) and dm.train_crops.jitter_share == 0.5
    batch = next(iter(dm.train_dataloader()))
    assert batch["cost_volume"].shape == (2, 7, 32, 32) and batch["cues"].shape == (2, 6, 32, 32)
    assert not (tmp_path / "matched" / dm.data_root.name / "training").exists()  # nothing cached for training
