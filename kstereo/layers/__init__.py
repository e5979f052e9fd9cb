"""Differentiable layers of the refiner, usable in any stereo network."""

from kstereo.layers.activations import LeakyHardswish, leaky_hardswish
from kstereo.layers.context import FastContextAggregation, min_max_avg_pool, upsample_level
from kstereo.layers.dropout import MCDropout, mc_dropout
from kstereo.layers.outlier_head import SeparableOutlierHead
from kstereo.layers.padding import ReplicateConv2d, ReplicatePad2d, replicate_pad2d
from kstereo.layers.truncate import CostVolumeTruncate, cost_volume_truncate
from kstereo.layers.variational import VariationalConv1x1, gaussian_kl

__all__ = [
    "CostVolumeTruncate",
    "FastContextAggregation",
    "LeakyHardswish",
    "MCDropout",
    "ReplicateConv2d",
    "ReplicatePad2d",
    "SeparableOutlierHead",
    "VariationalConv1x1",
    "cost_volume_truncate",
    "gaussian_kl",
    "leaky_hardswish",
    "mc_dropout",
    "min_max_avg_pool",
    "replicate_pad2d",
    "upsample_level",
]
