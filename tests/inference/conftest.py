import pytest
import torch

from kstereo.data.io import write_image
from kstereo.data.render import RenderConfig, render_scene
from kstereo.models import BayesianRefiner

CFG = RenderConfig(height=60, width=96, focal=87.0, min_disparity=4, max_disparity=20, supersample=1)


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    path = tmp_path_factory.mktemp("w") / "refiner.pt"
    model = BayesianRefiner(radius=3)
    torch.save({"model": {"radius": 3}, "state_dict": model.state_dict(), "meta": {"levels": 2}}, path)
    return path


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pair")
    scene = render_scene(11, CFG)
    write_image(folder / "left.png", scene["left"][0].numpy(), 16)
    write_image(folder / "right.png", scene["right"][0].numpy(), 16)
    return folder, scene
