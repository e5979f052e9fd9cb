import math

import torch

from kstereo.evaluation.per_image import TABLE5, image_row, method_row, scene_key, table5_lines, table5_rows


def _row(name, mae, density=0.5):
    return {"name": name, "mae_validated": mae, "density": density}


def test_table5_matches_scene_folders_and_averages_the_listed_scenes():
    results = {"per_image": {"r": [_row("Piano-perfect", 0.5), _row("Pipes_Q", 0.3), _row("PianoL", 0.9)]}}
    rows = table5_rows(results)
    assert rows["Pipes_Q"]["paper (ours)"] == 0.22 and rows["PianoL"]["DCNN"] is None
    lines = table5_lines(rows)
    assert lines[-1] == "| mean of 2 Table 5 scene(s) | 0.40 | 0.34 | 0.35 |"  # PianoL is not in Table 5
    assert "| PianoL | 0.90 (50%) | - | - |" in lines
    assert set(TABLE5["DCNN"]) == set(TABLE5["paper (ours)"]) and len(TABLE5["DCNN"]) == 10
    assert scene_key("Jadeplant-imperfect") == "Jadeplant"


def test_rows_scale_errors_and_name_empty_selections():
    known = torch.tensor([True, True, False])
    errors = {"r": torch.tensor([0.25, 0.5, 9.0]), "sgbm": torch.tensor([1.0, float("inf"), 1.0])}
    row = image_row("a", errors, "r", torch.tensor([0.0, 1.0, 0.0]), known, 4.0, 0.05)
    assert row["mae_validated"] == 1.0 and row["mae_all"] == 1.5 and row["density"] == 0.5
    assert math.isclose(row["inlier_proportion"], 2 / 3, rel_tol=1e-6) and row["on_validated"]["sgbm"] == 4.0
    none = image_row("b", errors, "r", torch.ones(3), known, 1.0, 0.05)
    assert none["validated_pixels"] == 0 and math.isnan(none["mae_validated"]) and none["density"] == 0
    assert method_row("a", errors["sgbm"], known, 1.0) == {"name": "a", "mae_all": 1.0, "density": 0.5}
