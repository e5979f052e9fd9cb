import pytest

def test_evaluating_no_pairs_is_named():
    from kstereo.evaluation import evaluate_pairs
    from kstereo.models import BayesianRefiner

    with pytest.raises(ValueError, match="no pairs to evaluate"):
        evaluate_pairs([], {"refiner": BayesianRefiner()}, 16, progress=False)
