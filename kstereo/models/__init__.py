"""Models built from :mod:`kstereo.layers`: the reference Bayesian refiner."""

from kstereo.models.fused import FusedRefiner
from kstereo.models.refiner import BayesianRefiner, RefinerOutput
from kstereo.models.sampling import mc_mode

__all__ = ["BayesianRefiner", "FusedRefiner", "RefinerOutput", "mc_mode"]
