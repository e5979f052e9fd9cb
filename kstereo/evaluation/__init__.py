"""Evaluation: datasets as pairs, the peers (closed forms, OpenCV, simple confidences), metrics,
the runner that pools them and the report that writes tables and figures."""

from kstereo.evaluation.baselines import opencv_sgbm, to_uint8
from kstereo.evaluation.datasets import apss_pairs, middlebury_pairs, motorcycle_pairs, rendered_pairs
from kstereo.evaluation.metrics import ause, calibration, disparity_metrics, sparsification, subpixel_gain
from kstereo.evaluation.report import write_report
from kstereo.evaluation.runner import Evaluation, evaluate_pairs

__all__ = [
    "Evaluation",
    "apss_pairs",
    "ause",
    "calibration",
    "disparity_metrics",
    "evaluate_pairs",
    "middlebury_pairs",
    "motorcycle_pairs",
    "opencv_sgbm",
    "rendered_pairs",
    "sparsification",
    "subpixel_gain",
    "to_uint8",
    "write_report",
]
