"""Losses: the mixture-sigma NLL and the adaptive schedule (sigma ramps, inlier reward)."""

from kstereo.losses.mixture_nll import MixtureSigmaNLL, mixture_sigma, mixture_sigma_nll
from kstereo.losses.schedule import InlierReward, SigmaSchedule, adaptive_ramp

__all__ = ["InlierReward", "MixtureSigmaNLL", "SigmaSchedule", "adaptive_ramp", "mixture_sigma", "mixture_sigma_nll"]
