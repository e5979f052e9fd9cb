"""Inference for users: the pipeline (match -> refine -> select), the selection of the
semi-dense map, tiled refinement, weights, pairs of files, results on disk, point clouds and
ONNX export."""

from kstereo.inference.geometry import StereoCalibration, disparity_to_points
from kstereo.inference.pipeline import MatchStage, PipelineResult, StereoPipeline, pretrained
from kstereo.inference.selection import Selection
from kstereo.inference.tiling import refine_tiled, tile_halo
from kstereo.inference.weights import WEIGHTS_DIR, load_refiner, load_weights, model_card, save_weights

__all__ = [
    "WEIGHTS_DIR",
    "MatchStage",
    "PipelineResult",
    "Selection",
    "StereoCalibration",
    "StereoPipeline",
    "disparity_to_points",
    "load_refiner",
    "load_weights",
    "model_card",
    "pretrained",
    "refine_tiled",
    "save_weights",
    "tile_halo",
]
