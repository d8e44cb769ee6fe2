"""`heap`: glibc's thresholds fixed, so freed large arrays leave the process (RSS measured)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from rail_localization import heap

SCRIPT = """
import sys
import numpy as np
import psutil
from rail_localization import heap
if sys.argv[1] == "bound":
    assert heap.bound_heap()
proc = psutil.Process()
big = np.ones(16 << 17)  # 16 MiB freed first: glibc's threshold would follow it up
del big
base = proc.memory_info().rss
keep = []
arrays = []
for i in range(200):  # 200 x 1 MiB arrays, a small object kept between them
    arrays.append(np.ones(1 << 17))
    keep.append(bytearray(4000))  # (malloc, not pymalloc)
del arrays
print((proc.memory_info().rss - base) / 2**20)
"""


def _grown_mib(mode: str) -> float:
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, mode], capture_output=True, text=True, check=True
    )
    return float(out.stdout.split()[-1])


@pytest.mark.skipif(heap._libc() is None, reason="not glibc")
def test_freed_arrays_leave_the_process_with_bound_heap() -> None:
    # without: the 200 MiB freed stay in the heap (pinned by the small arrays between them)
    assert _grown_mib("default") > 150.0
    assert _grown_mib("bound") < 20.0


@pytest.mark.skipif(heap._libc() is None, reason="not glibc")
def test_release_heap_and_bound_heap_report_glibc() -> None:
    assert heap.bound_heap(heap.MMAP_THRESHOLD, heap.TRIM_THRESHOLD) is True
    assert isinstance(heap.release_heap(), bool)


def test_bad_thresholds_are_a_value_error() -> None:
    with pytest.raises(ValueError, match="expected positive byte counts"):
        heap.bound_heap(0)
    with pytest.raises(ValueError, match="expected positive byte counts"):
        heap.bound_heap(1 << 20, -5)
