"""Lightning's advertising and foreign deprecation notices, silenced for the length of a run."""

from __future__ import annotations

import logging
import warnings
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["quiet_lightning"]

# Where Lightning's rank-zero messages are logged ("GPU available", tips, ...).
RANK_ZERO_LOGGERS = ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero")
# FutureWarnings that Lightning's own code triggers in PyTorch; nothing a user can act on.
FOREIGN_DEPRECATIONS = (r"`isinstance\(treespec, LeafSpec\)` is deprecated",)


class _DropTips(logging.Filter):
    """Drop Lightning's product tips ("💡 Tip: ... try installing litlogger / litmodels")."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).lstrip().startswith("💡 Tip:")


@contextmanager
def quiet_lightning() -> Iterator[None]:
    """Inside the block, Lightning shows no product tips and no deprecations of its own making.

    Everything else, warnings and errors included, still shows; the filters go when the block
    ends.

    Example:
        >>> log = logging.getLogger(RANK_ZERO_LOGGERS[0])
        >>> with quiet_lightning():
        ...     log.warning("💡 Tip: try installing something")  # dropped
        >>> log.filters
        []
    """
    tips = _DropTips()
    loggers = [logging.getLogger(name) for name in RANK_ZERO_LOGGERS]
    with warnings.catch_warnings():
        for message in FOREIGN_DEPRECATIONS:
            warnings.filterwarnings("ignore", message=message, category=FutureWarning)
        for logger in loggers:
            logger.addFilter(tips)
        try:
            yield
        finally:
            for logger in loggers:
                logger.removeFilter(tips)
