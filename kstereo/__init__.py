"""kstereo: differentiable stereo layers and a Bayesian semi-dense disparity refiner.

Public names resolve lazily, so ``import kstereo`` costs only what is used: the layers need
torch alone, while training pulls in Lightning and Hydra only when asked for.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "ZNCCCostVolume": "kstereo.matching",
    "zncc_cost_volume": "kstereo.matching",
    "HierarchicalZNCCMatcher": "kstereo.matching",
    "MatchResult": "kstereo.matching",
    "ConfidenceCues": "kstereo.matching.cues",
    "confidence_cues": "kstereo.matching.cues",
    "lookalike_disagreement": "kstereo.matching.lookalike",
    "cost_interpolation": "kstereo.matching.subpixel",
    "image_interpolation": "kstereo.matching.subpixel",
    "CostVolumeTruncate": "kstereo.layers",
    "cost_volume_truncate": "kstereo.layers",
    "FastContextAggregation": "kstereo.layers",
    "VariationalConv1x1": "kstereo.layers",
    "MCDropout": "kstereo.layers",
    "LeakyHardswish": "kstereo.layers",
    "leaky_hardswish": "kstereo.layers",
    "SeparableOutlierHead": "kstereo.layers",
    "ReplicatePad2d": "kstereo.layers",
    "replicate_pad2d": "kstereo.layers",
    "MixtureSigmaNLL": "kstereo.losses",
    "mixture_sigma_nll": "kstereo.losses",
    "SigmaSchedule": "kstereo.losses",
    "InlierReward": "kstereo.losses",
    "AdaptiveMixtureLoss": "kstereo.losses",
    "BayesianRefiner": "kstereo.models",
    "FusedRefiner": "kstereo.models",
    "PhotometricJitter": "kstereo.data.augment",
    "StereoCalibration": "kstereo.inference",
    "disparity_to_points": "kstereo.inference",
    "StereoPipeline": "kstereo.inference",
    "Selection": "kstereo.inference",
    "pretrained": "kstereo.inference",
    "refine_tiled": "kstereo.inference",
    "evaluate_pairs": "kstereo.evaluation",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'kstereo' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
