"""Inference for users: the pipeline (match -> refine -> select), the selection of the
semi-dense map, tiled refinement, weights, pairs of files, results on disk, point clouds,
ONNX export and whole datasets on many processes (:mod:`kstereo.inference.batch`, which
imports Lightning when one of its names is first used)."""

from __future__ import annotations

import importlib
from typing import Any

from kstereo.inference.geometry import StereoCalibration, disparity_to_points
from kstereo.inference.pipeline import MatchStage, PipelineResult, StereoPipeline, pretrained
from kstereo.inference.selection import Selection
from kstereo.inference.tiling import refine_tiled, tile_halo
from kstereo.inference.weights import WEIGHTS_DIR, load_refiner, load_weights, model_card, save_weights

# Lightning's distributed predict: resolved on first use, so that the pipeline stays light
_BATCH = ("BatchRefiner", "BatchReport", "PairsDataModule", "refine_dataset")

__all__ = [
    "WEIGHTS_DIR",
    "BatchRefiner",
    "BatchReport",
    "MatchStage",
    "PairsDataModule",
    "PipelineResult",
    "Selection",
    "StereoCalibration",
    "StereoPipeline",
    "disparity_to_points",
    "load_refiner",
    "load_weights",
    "model_card",
    "pretrained",
    "refine_dataset",
    "refine_tiled",
    "save_weights",
    "tile_halo",
]


def __getattr__(name: str) -> Any:
    if name in _BATCH:
        return getattr(importlib.import_module("kstereo.inference.batch"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
