"""Training: the LightningModule (imports Lightning; not pulled in by ``import kstereo``)."""

from kstereo.training.module import RefinerModule

__all__ = ["RefinerModule"]
