import resource

import numpy as np
import pytest

from kstereo.core import freed_memory_reused, reuse_freed_memory
from kstereo.core.memory import _is_glibc

GLIBC = _is_glibc()


def _faults_of_a_fresh_block(megabytes: int = 8) -> int:
    """Minor page faults of allocating, writing and freeing a large block."""
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    block = np.empty(megabytes * 1024 * 1024 // 8)
    block[:] = 1.0  # touch every page
    del block
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


def test_applies_once_and_reports_it():
    assert reuse_freed_memory() is GLIBC
    assert reuse_freed_memory() is GLIBC  # idempotent
    assert freed_memory_reused() is GLIBC


@pytest.mark.skipif(not GLIBC, reason="mallopt is glibc's")
def test_a_freed_block_is_reused_without_page_faults():
    reuse_freed_memory()
    _faults_of_a_fresh_block()  # the first one grows the heap
    # glibc's default maps an 8 MB block afresh every time and unmaps it when freed: about 500
    # faults each time on this project's machine (the kernel maps a few pages a fault)
    assert _faults_of_a_fresh_block() < 100


def test_elsewhere_nothing_is_changed(monkeypatch):
    from kstereo.core import memory

    monkeypatch.setattr(memory, "_applied", None)
    monkeypatch.setattr(memory, "_is_glibc", lambda: False)
    monkeypatch.setattr(memory, "_set_thresholds", lambda: pytest.fail("mallopt called off glibc"))
    assert memory.reuse_freed_memory() is False
    assert memory.freed_memory_reused() is False
