from pathlib import Path

import numpy as np
import pytest
import torch

from kstereo.data.render.textures import (
    PHOTOS,
    TEXTURE_KINDS,
    Textures,
    is_photo,
    load_photo,
    modulate,
    pattern_value,
    photo_files,
)


def test_every_listed_photo_loads_offline():
    for name in PHOTOS:
        photo = load_photo(name)
        assert photo.shape[:2] == (1, 3) and max(photo.shape[-2:]) <= 512, name
        assert abs(float(photo.mean())) < 1e-3 and abs(float(photo.std()) - 1) < 1e-3, name
    with pytest.raises(ValueError, match="unknown photo 'eagle': neither an image file"):
        load_photo("eagle")


def test_a_folder_of_the_users_photos(tmp_path):
    from kstereo.data.io import write_image

    scene = tmp_path / "scene"
    scene.mkdir()
    rng = np.random.default_rng(0)
    write_image(scene / "left.png", rng.random((40, 60, 3)).astype(np.float32), 8)
    write_image(tmp_path / "grey.png", rng.random((700, 30)).astype(np.float32), 8)
    (tmp_path / "notes.txt").write_text("not an image")
    files = photo_files(tmp_path)
    assert [Path(f).name for f in files] == ["grey.png", "left.png"] and all(is_photo(f) for f in files)
    colour, grey = load_photo(files[1]), load_photo(files[0])
    assert colour.shape == (1, 3, 40, 60) and not torch.equal(colour[0, 0], colour[0, 1])
    assert grey.shape == (1, 3, 512, 22)  # the long side area-downsampled to 512
    assert abs(float(grey.mean())) < 1e-4 and abs(float(grey.std()) - 1) < 1e-3
    assert not is_photo(str(tmp_path / "missing.png")) and not is_photo(str(tmp_path / "notes.txt"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no image files"):
        photo_files(tmp_path / "empty")
    with pytest.raises(ValueError, match="not found"):
        photo_files(tmp_path / "nowhere")


def test_the_data_module_textures_with_the_users_photos(tmp_path):
    from kstereo.data.datamodule import StereoDataModule
    from kstereo.data.io import DataError, write_image

    photos = tmp_path / "photos"
    photos.mkdir()
    write_image(photos / "a.png", np.random.default_rng(1).random((50, 50, 3)).astype(np.float32), 8)
    tiny = dict(cache_dir=tmp_path / "cache", train_scenes=1, val_scenes=1, height=48, width=64, max_disparity=40)
    plain = StereoDataModule(profile="randomised", **tiny)
    own = StereoDataModule(profile="randomised", photo_dir=str(photos), **tiny)
    assert own.ranges.photos[-1] == str((photos / "a.png").resolve()) and own.data_root != plain.data_root
    with pytest.raises(ValueError, match="photo textures"):
        StereoDataModule(photo_dir=str(photos), **tiny)  # active draws none
    with pytest.raises(DataError, match="data.photo_dir=.*not found"):
        StereoDataModule(profile="randomised", photo_dir=str(tmp_path / "nowhere"), **tiny)


@pytest.mark.parametrize("kind", ["stripes", "checker", "bricks"])
def test_patterns_are_bounded_and_repeat(kind):
    u, v = torch.rand(1000) * 10, torch.rand(1000) * 10
    value = pattern_value(kind, u, v)
    assert value.min() >= -1 and value.max() <= 1 and value.std() > 0.3
    shifted = pattern_value(kind, u + 4, v + 2)  # a brick is 2 periods wide, and rows alternate
    if kind == "bricks":  # the mortar repeats; each brick has its own shade
        assert torch.equal(shifted == -1, value == -1) and (value == -1).any()
    else:
        torch.testing.assert_close(shifted, value, atol=1e-4, rtol=0)


def _textures(kind: str) -> Textures:
    rot = torch.eye(3)[None].expand(2, 3, 3)
    return Textures(
        torch.tensor([TEXTURE_KINDS.index(kind), TEXTURE_KINDS.index("flat")]),
        rot,
        torch.zeros(2, 3),
        torch.tensor([0.002, 0.002]),
        torch.tensor([0.5, 0.5]),
        torch.tensor([0, 0]),
        ("camera",),
    )


@pytest.mark.parametrize("kind", ["photo", "stripes", "checker", "bricks"])
def test_texture_is_a_function_of_the_surface_point(kind):
    tex = _textures(kind)
    point = torch.rand(500, 3) * torch.tensor([0.5, 0.5, 0.0]) + torch.tensor([0.0, 0.0, 1.0])
    normal = torch.tensor([0.0, 0.0, -1.0]).expand(500, 3)
    obj = torch.zeros(500, dtype=torch.long)
    a = modulate(tex, obj, point, normal, torch.full((500, 3), 0.5))
    b = modulate(tex, obj, point.flip(0), normal, torch.full((500, 3), 0.5)).flip(0)
    assert torch.equal(a, b)  # the same points, in another order (another view): the same albedo
    assert a.std() > 0.05 and a.min() >= 0 and a.max() <= 1
    flat = modulate(tex, torch.ones(500, dtype=torch.long), point, normal, torch.full((500, 3), 0.5))
    assert torch.equal(flat, torch.full((500, 3), 0.5))  # textureless


def test_box_faces_get_their_own_planar_map():
    tex = _textures("stripes")
    # a point on the x face (normal x) is mapped by (y, z); on the z face by (x, y)
    p = torch.tensor([[0.0005, 0.0, 0.0]])
    on_z = modulate(tex, torch.zeros(1, dtype=torch.long), p, torch.tensor([[0.0, 0.0, 1.0]]), torch.full((1, 3), 0.5))
    on_x = modulate(tex, torch.zeros(1, dtype=torch.long), p, torch.tensor([[1.0, 0.0, 0.0]]), torch.full((1, 3), 0.5))
    assert float(on_z[0, 0]) > 0.7 and float(on_x[0, 0]) == 0.5  # stripe crest vs zero crossing
