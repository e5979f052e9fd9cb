"""Reuse of freed memory between frames (glibc's allocator).

A frame allocates tens of MB of large buffers (the matcher's volumes, the cues, the
refiner's bands) and frees them at its end. glibc serves each block over its mmap threshold
(128 KB to 32 MB, adapting) with its own mapping and gives it back to the system when freed,
so the next frame faults every page in again and the kernel zeroes it: thousands of minor page
faults a frame (what that costs: ``docs/results/implementation_timings.md``).
:func:`reuse_freed_memory` asks glibc to keep such blocks in its heaps
instead; the process then holds on to its peak working set, as a caching allocator does.

It changes the whole process, so the library never calls it on its own: the command lines
(``kstereo.refine``, ``kstereo.evaluate``, ``kstereo.benchmark pipeline``), which own their
process, do; a program that runs frames in a loop calls it once.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

__all__ = ["freed_memory_reused", "reuse_freed_memory"]

#: ``mallopt`` parameters (``malloc.h``).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3

#: Blocks up to this size come from the heaps (32 MB: the most glibc's own adaptive threshold
#: grows to on 64-bit systems); larger ones are still mapped on their own.
_MMAP_THRESHOLD = 32 * 1024 * 1024

#: Free memory at the top of a heap that glibc keeps rather than returns to the system.
_TRIM_THRESHOLD = 1024 * 1024 * 1024

_applied: bool | None = None  # None: not tried yet


def _is_glibc() -> bool:
    """Whether the C library is glibc (``confstr`` names it; other C libraries have no such key)."""
    try:
        return os.confstr("CS_GNU_LIBC_VERSION").startswith("glibc")
    except (AttributeError, ValueError, OSError):  # no confstr (Windows) or no such key (macOS, musl)
        return False


def reuse_freed_memory() -> bool:
    """Keep the large blocks that a frame frees for the next frame instead of giving them back
    to the system (glibc's ``mallopt``: the mmap threshold at 32 MB, the trim threshold at
    1 GB). Process-wide and idempotent; the command lines call it, and so can any program that
    runs frames in a loop (once, before the loop).

    Returns:
        Whether glibc accepted both settings: ``False`` where the C library is not glibc (macOS,
        Windows, musl), where nothing is changed. Under a preloaded allocator (jemalloc,
        tcmalloc) glibc's settings have no effect; those keep freed memory for reuse anyway.

    Example:
        >>> reuse_freed_memory() in (True, False)
        True
    """
    global _applied
    if _applied is None:
        _applied = _is_glibc() and _set_thresholds()
    return _applied


def _set_thresholds() -> bool:
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    # mallopt returns 1 on success
    mapped = mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD) == 1
    trimmed = mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD) == 1
    return mapped and trimmed


def freed_memory_reused() -> bool:
    """Whether :func:`reuse_freed_memory` has been called in this process and took effect.

    Example:
        >>> freed_memory_reused() in (True, False)
        True
    """
    return bool(_applied)
