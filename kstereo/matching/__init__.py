"""Matching: ZNCC cost volumes, the coarse-to-fine matcher and closed-form sub-pixel baselines."""

from kstereo.matching.hierarchical import HierarchicalZNCCMatcher, MatchResult, numba_available
from kstereo.matching.zncc import ZNCCCostVolume, zncc_cost_volume

__all__ = ["HierarchicalZNCCMatcher", "MatchResult", "ZNCCCostVolume", "numba_available", "zncc_cost_volume"]
