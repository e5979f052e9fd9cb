import pytest
import torch

from kstereo.evaluation import evaluate_pairs
from kstereo.evaluation.report import markdown_tables
from kstereo.inference import StereoPipeline
from kstereo.inference.selection import Selection
from kstereo.models import BayesianRefiner


def _pipe(max_disparity: int, refiner: BayesianRefiner | None = None, **selection) -> StereoPipeline:
    refiner = BayesianRefiner().eval() if refiner is None else refiner
    return StereoPipeline(refiner, max_disparity, Selection(**selection), levels=2)


def test_evaluating_no_pairs_is_named():
    with pytest.raises(ValueError, match="no pairs to evaluate"):
        evaluate_pairs([], {"refiner": _pipe(16)}, progress=False)


def test_a_pair_without_ground_truth_is_named():
    with pytest.raises(ValueError, match="pair 0 lacks disparity"):
        evaluate_pairs([{"left": torch.rand(1, 8, 24), "right": torch.rand(1, 8, 24)}], {"r": _pipe(8)}, progress=False)
    with pytest.raises(ValueError, match="needs at least one pipeline"):
        evaluate_pairs(_pairs(None), {}, progress=False)
    with pytest.raises(TypeError, match=r"pipelines\['r'\] must be a StereoPipeline, got BayesianRefiner"):
        evaluate_pairs(_pairs(None), {"r": BayesianRefiner()}, progress=False)


def _pairs(*max_disparities):
    from kstereo.data.render import RenderConfig, render_scene

    tiny = RenderConfig(height=40, width=64, min_disparity=3, max_disparity=10, supersample=1)
    pairs = []
    for seed, d_max in enumerate(max_disparities, 1):
        pair = {**render_scene(seed, tiny), "name": f"p{seed}", "scale": 2.0}
        pairs.append(pair if d_max is None else {**pair, "max_disparity": d_max})
    return pairs


@pytest.fixture(scope="module")
def run():
    torch.manual_seed(0)
    pipelines = {"refiner": _pipe(12), "other": _pipe(12)}
    return evaluate_pairs(_pairs(None, 20), pipelines, progress=False)


def test_each_pair_is_searched_to_its_own_max_disparity(run):
    rows = run.results["per_image"]["refiner"]
    assert [(r["name"], r["max_disparity"]) for r in rows] == [("p1", 12), ("p2", 20)]
    # the pixels whose search range leaves the frame (x < max_disparity) are not scored
    assert rows[0]["pixels"] <= 40 * (64 - 12) and rows[1]["pixels"] <= 40 * (64 - 20)
    assert rows[1]["pixels"] > 40 * (64 - 20) * 0.7


def test_per_image_rows_add_up_to_the_pooled_figures(run):
    results = run.results
    for method, pooled in results["methods"].items():
        images = results["per_image_methods"][method]
        weights = [r["density"] * p["pixels"] for r, p in zip(images, results["per_image"]["refiner"], strict=True)]
        mean = sum(w * r["mae_all"] for w, r in zip(weights, images, strict=True)) / sum(weights)
        assert mean == pytest.approx(pooled["mae_all"], rel=1e-4), method
    for ref in ("refiner", "other"):
        rows = results["per_image"][ref]
        n_val = sum(r["validated_pixels"] for r in rows)
        assert n_val / sum(r["pixels"] for r in rows) == pytest.approx(results["generalisation"][ref]["density"])
        for method, mae in results["on_refiner_validated"][ref].items():
            if method == "OpenCV SGBM":  # its own invalid pixels are left out per image
                continue
            # an image without validated pixels has no MAE there (nan) and weighs nothing
            per_image = sum(r["on_validated"][method] * r["validated_pixels"] for r in rows if r["validated_pixels"])
            per_image /= n_val
            assert per_image == pytest.approx(mae, rel=1e-4), (ref, method)
        assert all(r["on_validated"][ref] == r["mae_validated"] or r["validated_pixels"] == 0 for r in rows)
        assert all(0 <= r["inlier_proportion"] <= 1 and r["mae_all"] > 0 for r in rows)


def test_error_budget_of_each_refiner_adds_up_to_its_validated_mae(run):
    for ref, budget in run.results["error_budget"].items():
        assert budget["mae"] == pytest.approx(run.results["generalisation"][ref]["mae_validated"], rel=1e-5)
        gross = sum(share for low, _, share, _ in budget["bins"] if low >= 1.0)
        assert gross == pytest.approx(run.results["generalisation"][ref]["gross1_validated"], abs=1e-6)


def test_report_lists_the_images_and_writes_the_per_image_figures(run, tmp_path):
    from kstereo.evaluation import write_report
    from kstereo.evaluation.per_image import table5_rows

    results = {**run.results, "table5": table5_rows(run.results)}
    path = write_report(type(run)(results, run.maps), tmp_path, "tiny")
    text = path.read_text()
    row = results["per_image"]["refiner"][1]
    assert f"| p2 | {row['inlier_proportion']:.3f} | {row['density']:.3f} | {row['mae_validated']:.3f} |" in text
    assert "Per image, **other** (2 images)" in text
    assert "Error budget" in text and "| other | " in text[text.index("Error budget") :]
    assert (tmp_path / "error_budget.png").stat().st_size > 1000
    table5 = text[text.index("## Per scene, beside the paper's Table 5") : text.index("Per image, ")]
    assert "| p1 | " in table5 and "| p2 | " in table5 and "mean of" not in table5  # no Table 5 scene here
    for name in ("refiner", "other"):
        assert (tmp_path / f"per_image_{name}.png").stat().st_size > 1000
        assert (tmp_path / f"inlier_proportion_{name}.png").stat().st_size > 1000


@pytest.mark.slow  # two evaluations
def test_the_discontinuity_margin_narrows_the_validated_pixels_not_the_calibration():
    from kstereo.data.render import RenderConfig, render_scene
    from kstereo.evaluation import evaluate_pairs
    from kstereo.models import BayesianRefiner

    tiny = RenderConfig(height=48, width=64, min_disparity=2, max_disparity=12, supersample=1)
    pairs = [render_scene(seed, tiny) for seed in (3, 4)]
    refiner = BayesianRefiner().eval()
    runs = {m: evaluate_pairs(pairs, {"r": _pipe(16, refiner, discontinuity_margin=m)}, progress=False) for m in (0, 3)}
    plain, guarded = (runs[m].results for m in (0, 3))
    assert guarded["discontinuity_margin"] == 3 and plain["discontinuity_margin"] == 0
    assert guarded["generalisation"]["r"]["density"] < plain["generalisation"]["r"]["density"]
    assert guarded["generalisation"]["r"]["ece"] == plain["generalisation"]["r"]["ece"]
    assert guarded["generalisation"]["r"]["ause"] == plain["generalisation"]["r"]["ause"]
    inliers = [row["inlier_proportion"] for row in guarded["per_image"]["r"]]
    assert all(
        a <= b for a, b in zip(inliers, [row["inlier_proportion"] for row in plain["per_image"]["r"]], strict=True)
    )


@pytest.mark.slow  # evaluations of rendered pairs
def test_surfaces_nearer_than_the_search_range_are_also_reported_apart():
    torch.manual_seed(0)
    pairs = _pairs(None)
    near = pairs[0]["disparity"].clone()
    near[..., :20, :] = 40.0  # the top rows nearer than the 24 px search range (the scene: ~16 px)
    pairs[0] = {**pairs[0], "disparity": near}
    run = evaluate_pairs(pairs, {"refiner": _pipe(24)}, progress=False)
    known = torch.isfinite(near) & (near > 0) & (torch.arange(64) >= 24)  # no mask: every finite pixel
    assert run.results["beyond_range_share"] == pytest.approx(float((known & (near > 24)).sum() / known.sum()))
    assert 0.3 < run.results["beyond_range_share"] < 0.7
    everywhere = run.results["generalisation"]["refiner"]
    within = run.results["generalisation_in_range"]["refiner"]
    assert set(within) == set(everywhere) and within["density"] != everywhere["density"]
    # the unmatchable half is gross wherever it is validated; within the range it is not counted
    assert within["gross1_validated"] < everywhere["gross1_validated"]
    lines = markdown_tables(run.results)
    assert any(line.startswith("The same without the") and "beyond the search range" in line for line in lines)
    assert not any(line.startswith("The same without the") for line in markdown_tables(_run_results()))


def _run_results() -> dict:
    """A run whose ground truth lies within the search range everywhere."""
    return evaluate_pairs(_pairs(None), {"refiner": _pipe(24)}, progress=False).results


def test_labelled_stage_searches_the_pairs_range_and_counts_as_the_evaluation():
    from kstereo.data.render import RenderConfig, render_scene
    from kstereo.evaluation.runner import evaluable_ground_truth, labelled_stage

    pair = render_scene(5, RenderConfig(height=40, width=64, min_disparity=2, max_disparity=10, supersample=1))
    pair = {**pair, "max_disparity": 12}
    pipeline = StereoPipeline(BayesianRefiner(radius=2), 20, Selection(screen_calibration=None), levels=2)
    pipe, stage, gt, known = labelled_stage(pipeline, pair)
    assert pipe.max_disparity == 12 and pipeline.max_disparity == 20  # the caller's pipeline is kept
    expected_gt, expected_known = evaluable_ground_truth(pair, "pair", 12)
    assert torch.equal(known, expected_known) and torch.equal(gt, expected_gt)
    direct = pipe.match(pair["left"][None], pair["right"][None], all_maps=True)
    assert torch.equal(stage.match.disparity, direct.match.disparity)
    assert stage.full_search_margin is not None and stage.cues is not None  # every map
    with pytest.raises(ValueError, match="lacks disparity"):
        labelled_stage(pipeline, {k: v for k, v in pair.items() if k != "disparity"})
