"""The allocator setting the compiled steps need: freed memory kept for reuse.

ST2's compiled step and forward allocate activation buffers of several MB on every call
(numba's np.empty, i.e. glibc's malloc). By default glibc hands such blocks back to the
kernel when they are freed (mmap'd blocks above its mmap threshold; the heap's top above its
trim threshold), so the next call faults every page in again: about 30 % of an ST2 step's
time went to the kernel's page faults (perf), and an ST2 step took 140 ms instead of 87
(benchmarks in docs/speed.md). `keep_freed_memory()` raises both thresholds for this
process, so freed blocks stay in the heap and are reused. It changes no number a
computation gives, only where its memory comes from; the process keeps its peak heap.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import functools

M_TRIM_THRESHOLD = -1  # glibc's mallopt parameters (malloc.h)
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 256 << 20  # blocks up to 256 MB come from the heap
TRIM_THRESHOLD = 1 << 30  # the heap's free top is handed back only above 1 GB


@functools.cache
def keep_freed_memory() -> bool:
    """Once per process: ask glibc's malloc to keep freed memory (see the module docstring).
    True if it took both settings; False where the C library is not glibc (nothing changes)."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and \
        bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
