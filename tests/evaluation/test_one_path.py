"""One path from a pair to its validated map: evaluation, the refine command and the pipeline agree.

The figures we publish come from :func:`~kstereo.evaluation.evaluate_pairs`; the map users get
comes from :class:`~kstereo.inference.StereoPipeline` (and the ``refine`` command). These tests
pin that they are the same map, bit for bit.
"""

from pathlib import Path

import numpy as np
import pytest
import torch

from kstereo.data.io import read_pfm, write_image
from kstereo.data.render import RenderConfig, render_scene
from kstereo.evaluation import evaluate_pairs
from kstereo.evaluation.datasets import motorcycle_pairs, real_pairs
from kstereo.inference import StereoPipeline
from kstereo.inference.selection import Selection
from kstereo.inference.weights import save_weights, shipped_weights

REAL = Path(__file__).resolve().parents[3] / "shared" / "real" / "labelled"
TINY = RenderConfig(height=48, width=80, min_disparity=3, max_disparity=14, supersample=1)


def _assert_evaluated_as_the_pipeline_maps(pairs: list[dict], pipelines: dict[str, StereoPipeline]) -> None:
    run = evaluate_pairs(pairs, pipelines, progress=False)
    assert len(run.maps) == min(len(pairs), 2)
    for pair, maps in zip(pairs, run.maps, strict=False):
        for name, pipe in pipelines.items():
            ranged = pipe.with_range(int(pair.get("max_disparity") or pipe.max_disparity))
            out = ranged(pair["left"][None], pair["right"][None])  # refines the candidates alone
            assert torch.equal(maps["validated"][name], out.validated[0, 0]), name
            # the figures rate the network everywhere: its prediction at every pixel
            stage = ranged.match(pair["left"][None], pair["right"][None], all_maps=True)
            disparity, p_out = ranged.predict(stage, everywhere=True)
            screened = ranged.select(stage, disparity, p_out).p_out
            assert torch.equal(maps["preds"][name], disparity[0, 0]), name
            assert torch.equal(maps["p_out"][name], screened[0, 0]), name
            per_image = next(r for r in run.results["per_image"][name] if r["name"] == maps["name"])
            known = torch.isfinite(maps["gt"])
            known &= torch.arange(known.shape[-1]) >= ranged.max_disparity
            if pair.get("mask") is not None:
                known &= pair["mask"][0]
            assert per_image["validated_pixels"] == int((out.validated[0, 0] & known).sum())


def _shipped(max_disparity: int, **options) -> dict[str, StereoPipeline]:
    return {"refiner": StereoPipeline.from_pretrained(max_disparity, **options)}


@pytest.mark.slow  # evaluations of rendered pairs
def test_evaluation_validates_what_the_pipeline_validates_on_renders():
    pairs = [render_scene(seed, TINY) for seed in (1, 2)]
    for pair in pairs:
        pair["mask"] = ~pair["occlusion"]
    _assert_evaluated_as_the_pipeline_maps(pairs, _shipped(20, levels=2))


@pytest.mark.slow  # five pipelines on rendered pairs
def test_tiled_layer_by_layer_and_other_selections_evaluate_as_they_run():
    pairs = [render_scene(seed, TINY) for seed in (3, 4)]
    pipelines = {
        "tiled": StereoPipeline.from_pretrained(20, levels=2, tile=32),
        "layer by layer": StereoPipeline.from_pretrained(20, levels=2, fused=False),
        "loose": StereoPipeline.from_pretrained(20, Selection(0.2, 1, 0.0, None), levels=2),
    }
    _assert_evaluated_as_the_pipeline_maps(pairs, pipelines)


@pytest.mark.slow  # evaluations in every module mode
def test_the_refiner_is_run_in_its_single_pass_whatever_its_mode():
    """After ``.train()`` (or inside ``mc_mode``) the module samples; the pipeline must not."""
    from kstereo.models.sampling import mc_mode

    scene = render_scene(5, TINY)
    left, right = scene["left"][None], scene["right"][None]
    for fused, tile in ((False, None), (False, 32), (True, None)):
        pipe = StereoPipeline.from_pretrained(20, levels=2, fused=fused, tile=tile)
        expected = pipe(left, right)
        pipe.refiner.train()
        with mc_mode(pipe.refiner):
            again = pipe(left, right)
        assert torch.equal(again.disparity, expected.disparity) and torch.equal(again.validated, expected.validated)


def test_weights_of_another_window_and_level_count_evaluate_with_their_own(tmp_path):
    path = save_weights(shipped_weights(), tmp_path / "w5.pt", meta={"window": 5, "levels": 2})
    scene = render_scene(6, TINY)
    scene["mask"] = ~scene["occlusion"]
    own = StereoPipeline.from_checkpoint(path, 20)
    assert (own.matcher.window, own.matcher.levels) == (5, 2)
    run = evaluate_pairs([scene], {"w5": own}, progress=False)
    assert run.results["selection"]["w5"]["window"] == 5 and run.results["selection"]["w5"]["levels"] == 2
    assert run.results["selection"]["w5"]["discontinuity_margin"] == 2  # half its own window
    left, right = scene["left"][None], scene["right"][None]
    assert not torch.equal(own(left, right).validated, StereoPipeline.from_pretrained(20)(left, right).validated)


def test_the_refine_command_writes_the_pipelines_map(tmp_path):
    from kstereo.inference.pairs import load_pair
    from kstereo.refine import main

    scene = render_scene(7, TINY)
    for side in ("left", "right"):
        write_image(tmp_path / f"{side}.png", scene[side][0].numpy(), 16)
    out = tmp_path / "out"
    files = [str(tmp_path / "left.png"), str(tmp_path / "right.png")]
    assert main([*files, "--max-disparity", "20", "--output", str(out)]) == 0
    left, right = load_pair(tmp_path / "left.png", tmp_path / "right.png")
    expected = StereoPipeline.from_pretrained(20)(left, right)
    semi = read_pfm(out / "disparity_semidense.pfm")
    assert np.array_equal(np.isfinite(semi), expected.validated[0, 0].numpy())
    assert np.array_equal(read_pfm(out / "p_out.pfm"), expected.p_out[0, 0].numpy())
    assert np.array_equal(semi[np.isfinite(semi)], expected.disparity[0, 0][expected.validated[0, 0]].numpy())


@pytest.mark.slow
def test_evaluation_validates_what_the_pipeline_validates_on_motorcycle():
    _assert_evaluated_as_the_pipeline_maps(list(motorcycle_pairs()), _shipped(80))


@pytest.mark.slow
@pytest.mark.skipif(not REAL.is_dir(), reason="shared/real is not on this machine")
def test_evaluation_validates_what_the_pipeline_validates_on_a_real_scene():
    pairs = list(real_pairs(REAL, ["mb2003_teddy"]))
    assert pairs[0]["max_disparity"] == 64 and pairs[0]["left"].shape[0] == 3  # colour, its own range
    _assert_evaluated_as_the_pipeline_maps(pairs, _shipped(160))
