"""kstereo.training.quiet: Lightning's tips and foreign deprecations go, the rest stays."""

import logging
import warnings

import pytest

from kstereo.training.quiet import FOREIGN_DEPRECATIONS, RANK_ZERO_LOGGERS, quiet_lightning

LEAFSPEC = "`isinstance(treespec, LeafSpec)` is deprecated, use `isinstance(treespec, TreeSpec)` instead."


class Collect(logging.Handler):
    def __init__(self):
        super().__init__()
        self.messages = []

    def emit(self, record):
        self.messages.append(record.getMessage())


@pytest.fixture
def rank_zero():
    logger = logging.getLogger(RANK_ZERO_LOGGERS[0])
    handler = Collect()
    logger.addHandler(handler)
    yield logger, handler.messages
    logger.removeHandler(handler)


def test_tips_dropped_other_messages_kept(rank_zero):
    logger, messages = rank_zero
    with quiet_lightning():
        logger.warning("💡 Tip: For seamless cloud logging, try installing litlogger")
        logger.warning("GPU available: False, used: False")
    logger.warning("💡 Tip: shown again after the block")
    assert messages == ["GPU available: False, used: False", "💡 Tip: shown again after the block"]
    assert logging.getLogger(RANK_ZERO_LOGGERS[0]).filters == []


def test_lightning_trainer_shows_no_tip(rank_zero, tmp_path):
    import lightning as L

    _, messages = rank_zero
    with quiet_lightning():
        L.Trainer(default_root_dir=tmp_path, logger=L.pytorch.loggers.CSVLogger(tmp_path), enable_progress_bar=False)
    assert messages and not [m for m in messages if "Tip" in m or "litlogger" in m]


def test_only_the_foreign_deprecation_is_ignored():
    assert FOREIGN_DEPRECATIONS
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with quiet_lightning():
            warnings.warn(LEAFSPEC, FutureWarning, stacklevel=1)
            warnings.warn("a real deprecation of ours", FutureWarning, stacklevel=1)
            warnings.warn(LEAFSPEC, UserWarning, stacklevel=1)  # another category: kept
        warnings.warn(LEAFSPEC, FutureWarning, stacklevel=1)  # after the block: kept
    assert [(str(w.message)[:20], w.category) for w in caught] == [
        ("a real deprecation o", FutureWarning),
        (LEAFSPEC[:20], UserWarning),
        (LEAFSPEC[:20], FutureWarning),
    ]
