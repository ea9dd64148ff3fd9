"""glibc heap thresholds for the batched env.

A batched step allocates and frees some fifty arrays of 0.03-3 MB. With glibc's default (dynamic)
thresholds the larger ones come from fresh ``mmap`` pages or from heap memory that the previous
step's ``free`` trimmed back to the system, so every step page-faults on memory it just released
(~200 faults per step at N=4096) and starts with cold caches: ~20 % of the step. Raising the
``mmap`` threshold to its maximum and the trim threshold to 128 MB keeps that memory in the heap
for reuse, as ``MALLOC_MMAP_THRESHOLD_`` / ``MALLOC_TRIM_THRESHOLD_`` would. Process-wide (only
when memory goes back to the system changes); a no-op off glibc.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD = -1  # glibc mallopt parameters (malloc.h)
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 << 20  # [B] glibc's largest (HEAP_MAX_SIZE / 2 on 64-bit)
TRIM_THRESHOLD = 128 << 20  # [B] free heap top kept before it is returned

_applied = False


def keep_heap() -> bool:
    """Set the thresholds once per process; True if they are in effect."""
    global _applied
    if _applied:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    ok = mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
    _applied = ok and mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
    return _applied


__all__ = ["keep_heap"]
