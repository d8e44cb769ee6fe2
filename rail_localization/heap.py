"""The C heap of a long post-process: large blocks given back to the system when freed.

glibc's ``malloc`` raises its mmap threshold each time a large block is freed (up to 32 MiB),
so after the first whole-run array is freed, every later array below that size comes from
the heap, and freed heap pages in the middle of it are kept by the process: the peak
resident memory of a post-process grew with the run although what it held did not (a
40-minute bag: the parent held ~40 MB of freed heap while it wrote the outputs).
`bound_heap` fixes the threshold (blocks at or above it are mapped on their own and unmapped
when freed) and the trim threshold; `release_heap` hands the free heap pages back
(``malloc_trim``), e.g. before forking a worker that would otherwise share them. Both are
no-ops where the C library is not glibc. No result depends on them: only where the bytes
live.
"""

from __future__ import annotations

import ctypes
import sys
from functools import cache
from typing import Any

M_TRIM_THRESHOLD = -1  # glibc malloc.h
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 256 * 1024  # bytes (a 40-minute bag: 317 MB peak PSS; 1 MiB: 347 MB)
TRIM_THRESHOLD = 1024 * 1024  # bytes of free heap top kept before it is given back


@cache
def _libc() -> Any:
    """glibc (ctypes), or None (another C library, or not Linux)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None)
        libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.malloc_trim.argtypes = [ctypes.c_size_t]
        return libc
    except (OSError, AttributeError):  # no mallopt / malloc_trim: not glibc
        return None


def bound_heap(mmap_threshold: int = MMAP_THRESHOLD, trim_threshold: int = TRIM_THRESHOLD) -> bool:
    """Fix glibc's mmap threshold (bytes; blocks at least this large are unmapped when
    freed) and trim threshold (bytes of free heap top kept). True if glibc took both;
    forked children inherit them. ValueError for a threshold below 1."""
    if mmap_threshold < 1 or trim_threshold < 1:
        raise ValueError(
            f"heap thresholds {mmap_threshold}, {trim_threshold}: expected positive byte counts"
        )
    libc = _libc()
    if libc is None:
        return False
    ok = libc.mallopt(M_MMAP_THRESHOLD, int(mmap_threshold)) == 1
    return bool(libc.mallopt(M_TRIM_THRESHOLD, int(trim_threshold)) == 1 and ok)


def release_heap() -> bool:
    """Give the free heap pages back to the system (``malloc_trim(0)``); True if any was."""
    libc = _libc()
    if libc is None:
        return False
    return bool(libc.malloc_trim(0) == 1)
