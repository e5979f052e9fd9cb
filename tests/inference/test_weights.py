import numpy as np
import pytest
import torch

from kstereo.inference import StereoPipeline
from kstereo.inference.weights import load_refiner, save_weights
from kstereo.models import BayesianRefiner
from kstereo.training.checkpoint import CheckpointError


def test_other_architecture_names_tensors(tmp_path):
    path = tmp_path / "w.pt"
    state = BayesianRefiner(radius=2).state_dict()
    torch.save({"model": {"radius": 3}, "state_dict": state}, path)
    with pytest.raises(CheckpointError, match="another architecture.*stem.0.weight"):
        StereoPipeline.from_checkpoint(path)


def test_pickled_objects_are_refused(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"model": {"radius": 3}, "state_dict": {}, "meta": {"x": np.dtype("float32").type}}, path)
    with pytest.raises(CheckpointError, match="refused"):
        StereoPipeline.from_checkpoint(path)


@pytest.mark.parametrize(
    "content",
    [b"", b"\x00" * 64, bytes(range(256)) * 8, b"PK\x03\x04 truncated zip", b"\x89PNG\r\n\x1a\n not weights"],
    ids=["empty", "zeros", "random bytes", "truncated zip", "an image"],
)
def test_a_file_that_is_no_checkpoint_is_named(tmp_path, content):
    path = tmp_path / "weights.pt"
    path.write_bytes(content)
    with pytest.raises(CheckpointError, match="weights.pt: not a"):
        load_refiner(path)


def test_plain_data_that_is_no_weights_file(tmp_path):
    path = tmp_path / "list.pt"
    torch.save([1, 2, 3], path)
    with pytest.raises(CheckpointError, match="neither a kstereo weights file nor a Lightning checkpoint"):
        load_refiner(path)


def test_save_weights_round_trip(tmp_path):
    model = BayesianRefiner(radius=2)
    source = tmp_path / "source.pt"
    torch.save({"model": {"radius": 2}, "state_dict": model.state_dict()}, source)
    path = save_weights(source, tmp_path / "out" / "copy.pt", meta={"levels": 2})
    refiner, config = load_refiner(path)
    assert config["levels"] == 2 and not refiner.training
    for key, value in model.state_dict().items():
        assert torch.equal(refiner.state_dict()[key], value), key
    assert sorted(p.name for p in path.parent.iterdir()) == ["copy.pt"]  # no temporary left
