"""Training: the LightningModule and the run's report (imports Lightning; not pulled in by ``import kstereo``)."""

from kstereo.training.callbacks import EpochReport
from kstereo.training.module import RefinerModule

__all__ = ["EpochReport", "RefinerModule"]
