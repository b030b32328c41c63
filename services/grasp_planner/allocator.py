"""The C allocator's settings for the planner's process (glibc; elsewhere nothing changes).

A plan allocates and frees arrays of a few MB (candidates x points) dozens of times. With glibc's
defaults the first plan of a process gets each from ``mmap`` and gives it back on free, and later
plans hand freed heap back to the system at its top: every new array is touched page by page again,
which costs more than the arithmetic on it. :func:`keep_working_memory` serves arrays below
``mmap_threshold_bytes`` from the heap and keeps up to ``trim_threshold_bytes`` of freed heap for the
next array: the planner's resident memory stays at its working set (tens of MB).

Measured on the 2-core development machine (the service's setup, then its handler on the captured
mug request; 12 processes each, alternated, load 1.2-1.3): the first plan 140 -> 121 ms (median),
first over warm 1.3 -> 1.1; warm plans unchanged within the noise.
"""

from __future__ import annotations

import ctypes

#: glibc's ``mallopt`` parameters (malloc.h).
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3


def keep_working_memory(mmap_threshold_bytes: int = 32 << 20, trim_threshold_bytes: int = 256 << 20) -> bool:
    """Set glibc's mmap and trim thresholds (before the first large allocation); ``False`` where the C
    library has no ``mallopt`` or refuses."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, mmap_threshold_bytes)) and bool(mallopt(M_TRIM_THRESHOLD,
                                                                              trim_threshold_bytes))
