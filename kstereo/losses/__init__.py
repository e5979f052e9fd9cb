"""Losses: the mixture-sigma NLL, the adaptive schedule (sigma ramps, inlier reward) and the
self-supervised objectives of adaptation (photometric, left-right, self-labels, posterior pull)."""

from kstereo.losses.mixture_nll import MixtureSigmaNLL, mixture_log_sigma, mixture_sigma, mixture_sigma_nll
from kstereo.losses.objective import AdaptiveMixtureLoss
from kstereo.losses.schedule import InlierReward, SigmaSchedule, adaptive_ramp
from kstereo.losses.self_supervised import (
    LeftRightConsistencyLoss,
    OutlierSelfLabelLoss,
    PhotometricZNCCLoss,
    PosteriorPull,
    l2_sp,
    left_right_consistency_loss,
    left_right_difference,
    occlusion_mask,
    outlier_self_labels,
    photometric_zncc_cost,
    photometric_zncc_loss,
    sample_rows,
    self_label_bce,
)

__all__ = [
    "AdaptiveMixtureLoss",
    "InlierReward",
    "LeftRightConsistencyLoss",
    "MixtureSigmaNLL",
    "OutlierSelfLabelLoss",
    "PhotometricZNCCLoss",
    "PosteriorPull",
    "SigmaSchedule",
    "adaptive_ramp",
    "l2_sp",
    "left_right_consistency_loss",
    "left_right_difference",
    "mixture_log_sigma",
    "mixture_sigma",
    "mixture_sigma_nll",
    "occlusion_mask",
    "outlier_self_labels",
    "photometric_zncc_cost",
    "photometric_zncc_loss",
    "sample_rows",
    "self_label_bce",
]
