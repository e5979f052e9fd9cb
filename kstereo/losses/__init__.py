"""Losses: the mixture-sigma NLL and the adaptive schedule (sigma ramps, inlier reward)."""

from kstereo.losses.mixture_nll import MixtureSigmaNLL, mixture_log_sigma, mixture_sigma, mixture_sigma_nll
from kstereo.losses.objective import AdaptiveMixtureLoss
from kstereo.losses.schedule import InlierReward, SigmaSchedule, adaptive_ramp

__all__ = [
    "AdaptiveMixtureLoss",
    "InlierReward",
    "MixtureSigmaNLL",
    "SigmaSchedule",
    "adaptive_ramp",
    "mixture_log_sigma",
    "mixture_sigma",
    "mixture_sigma_nll",
]
