import pytest

from kstereo.evaluation import evaluate_pairs
from kstereo.models import BayesianRefiner


def test_evaluating_no_pairs_is_named():
    with pytest.raises(ValueError, match="no pairs to evaluate"):
        evaluate_pairs([], {"refiner": BayesianRefiner()}, 16, progress=False)


def test_a_pair_without_ground_truth_is_named():
    import torch

    with pytest.raises(ValueError, match="pair 0 lacks disparity"):
        evaluate_pairs([{"left": torch.rand(1, 8, 24), "right": torch.rand(1, 8, 24)}], {}, 8, progress=False)
